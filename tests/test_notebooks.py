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

    notebooks.execute(ROOT / "results" / "quick", tmp_path, names=[path.stem])
    for name in FIGURES[path.stem]:
        figure = tmp_path / f"{name}.png"
        assert figure.is_file() and figure.stat().st_size > 10_000, name
