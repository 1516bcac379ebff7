"""The notebooks run on the small committed results set (results/quick) and write their figures."""
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
FIGURES = {"agility": ["fig3_turning_yaw_rate", "fig4_running_velocity", "fig5_run_steer"],
           "adaptation": ["table1_payload", "fig6_offset_load_pitch"],
           "terrain": ["fig7_stairs_foot_heights", "fig7_stairs_distance"],
           "capability": ["curves_agility_adaptation", "curves_stairs"]}


def test_every_notebook_is_checked():
    assert sorted(p.stem for p in NOTEBOOKS) == sorted(FIGURES)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes_and_writes_figures(path, tmp_path):
    pytest.importorskip("nbclient")
    from rlmpc_jax.experiments import notebooks

    quick = ROOT / "results" / "quick"
    notebooks.execute(quick, tmp_path, names=[path.stem], curves=quick)
    for name in FIGURES[path.stem]:
        figure = tmp_path / f"{name}.png"
        assert figure.is_file() and figure.stat().st_size > 10_000, name


def test_a_missing_input_stops_the_notebook_before_its_figure(tmp_path, capsys):
    """The README's command with a curve missing: one line naming the file, exit 2, and the
    figure already there is kept (it was overwritten with empty axes reading "not found")."""
    import shutil

    pytest.importorskip("nbclient")
    from rlmpc_jax.experiments import notebooks

    curves, figures = tmp_path / "curves", tmp_path / "figures"
    curves.mkdir()
    figures.mkdir()
    for path in (ROOT / "results" / "quick").glob("curve_*.json"):
        if path.name != "curve_yaw.json":
            shutil.copy(path, curves)
    kept = figures / "curves_agility_adaptation.png"
    kept.write_bytes(b"an older figure")
    # Only the capability notebook reads curves; run it alone through the command's own path.
    code = notebooks.main(["results=" + str(ROOT / "results" / "quick"), f"curves={curves}",
                           f"figures={figures}"], names=["capability"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "capability.ipynb: FileNotFoundError" in err and "curve_yaw.json not found" in err
    assert kept.read_bytes() == b"an older figure"
