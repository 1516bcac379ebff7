"""tools/gpu_parts.sh: a file split into carried parts, taken one call at a time, joins back to
the same bytes (its sha256 checked), and a missing or damaged part is one line, not a file."""
from __future__ import annotations

import os
import pathlib
import shutil
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "gpu_parts.sh"

pytestmark = pytest.mark.skipif(shutil.which("bash") is None or shutil.which("split") is None,
                                reason="needs bash and coreutils' split")


def _run(*args, cwd):
    return subprocess.run(["bash", str(TOOL), *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=60)


def _split(tmp_path, size=int(2.5 * 2**20)):
    data = os.urandom(size)
    wheel = tmp_path / "pkg-1.0-py3-none-any.whl"
    wheel.write_bytes(data)
    done = _run("split", wheel, tmp_path / "parts", 1, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    return data, wheel.name


def test_parts_taken_one_by_one_join_to_the_same_bytes(tmp_path):
    data, name = _split(tmp_path)
    parts = sorted((tmp_path / "parts").iterdir())
    assert [p.name for p in parts] == ["1", "2", "3"]  # 2.5 MiB in parts of at most 1 MiB
    assert all(f.stat().st_size <= 2**20 for p in parts for f in p.iterdir())
    for part in parts:  # each call carries one part folder; paths relative, as on the machine
        assert _run("take", f"parts/{part.name}", "store", cwd=tmp_path).returncode == 0
    joined = _run("join", "store", "wheels", cwd=tmp_path)
    assert joined.returncode == 0, joined.stderr
    assert (tmp_path / "wheels" / name).read_bytes() == data


def test_a_missing_or_damaged_part_is_one_line(tmp_path):
    _, name = _split(tmp_path)
    for k in (1, 3):
        _run("take", tmp_path / "parts" / str(k), tmp_path / "store", cwd=tmp_path)
    missing = _run("join", tmp_path / "store", tmp_path / "wheels", cwd=tmp_path)
    assert missing.returncode == 2
    assert missing.stderr == f"gpu_parts: join: 2 of 3 parts of {name} in '{tmp_path}/store'\n"
    _run("take", tmp_path / "parts" / "2", tmp_path / "store", cwd=tmp_path)
    part = next((tmp_path / "store").glob("*.part.001"))
    damaged = bytearray(part.read_bytes())
    damaged[7] ^= 0xFF
    part.write_bytes(bytes(damaged))
    bad = _run("join", tmp_path / "store", tmp_path / "wheels", cwd=tmp_path)
    assert bad.returncode == 1 and "sha256 differs" in bad.stderr
    assert len(bad.stderr.splitlines()) == 1
    assert not (tmp_path / "wheels" / name).exists()  # no damaged wheel left to install


def test_a_name_with_spaces_and_one_part(tmp_path):
    """A file smaller than one part is one part; a name with spaces survives split, take, join."""
    wheel = tmp_path / "my pkg.whl"
    wheel.write_bytes(b"abc" * 1000)
    assert _run("split", wheel, "parts", cwd=tmp_path).returncode == 0
    assert [p.name for p in (tmp_path / "parts").iterdir()] == ["1"]
    took = _run("take", "parts/1", "store", cwd=tmp_path)
    assert took.stdout == "took my pkg.whl.part.000 into store\n"
    assert _run("join", "store", "out", cwd=tmp_path).returncode == 0
    assert (tmp_path / "out" / "my pkg.whl").read_bytes() == wheel.read_bytes()


def test_a_store_of_two_files_is_refused(tmp_path):
    for name in ("a.whl", "b.whl"):
        (tmp_path / name).write_bytes(name.encode() * 100)
        _run("split", tmp_path / name, f"parts_{name}", cwd=tmp_path)
        _run("take", f"parts_{name}/1", "store", cwd=tmp_path)
    done = _run("join", "store", "out", cwd=tmp_path)
    assert done.returncode == 2 and "holds the parts of 2 files" in done.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, message", [
    (["split", "nofile", "parts"], "split: FILE='nofile' is not a file"),
    (["split", "empty.whl", "parts"], "split: FILE='empty.whl' is empty"),
    (["split", "w.whl", "taken"], "split: DIR='taken' exists"),
    (["split", "w.whl", "parts", "0"], "split: MIB='0'; allowed: a whole number 1 .. 60"),
    (["take", "parts/9", "store"], "take: PART_DIR='parts/9' is not a folder"),
    (["pack"], "mode='pack'; allowed: split, take, join"),
])
def test_bad_arguments_are_one_line(tmp_path, args, message):
    (tmp_path / "w.whl").write_bytes(b"x")
    (tmp_path / "empty.whl").write_bytes(b"")
    (tmp_path / "taken").mkdir()
    done = _run(*args, cwd=tmp_path)
    assert done.returncode == 2 and message in done.stderr
    assert len(done.stderr.splitlines()) == 1
