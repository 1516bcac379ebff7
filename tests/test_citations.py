"""The repository speaks for itself: no citation of a document users do not have."""
import pathlib
import subprocess

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_no_file_cites_the_brief_or_a_path_outside_the_repository():
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True,
                           text=True).stdout.split()
    if not files:  # not a git checkout (e.g. an sdist): check the sources we ship
        files = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*.py") if ".venv" not in p.parts]
    offenders = []
    for name in files:
        path = ROOT / name
        if (path.suffix not in (".py", ".md", ".ipynb", ".yaml", ".sh", ".toml")
                or name == "tests/test_citations.py"):
            continue
        text = path.read_text(errors="ignore")
        for needle in ("SPEC §", "SPEC.md", "../shared"):
            if needle in text:
                offenders.append(f"{name}: {needle}")
    assert not offenders, offenders
