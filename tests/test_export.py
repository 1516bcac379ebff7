"""ONNX export (rlmpc_jax.export): every committed policy's graph, run in ONNX Runtime, returns
what the numpy loader returns; its metadata carries the layout, bounds and provenance."""
import json
import pathlib

import numpy as np
import pytest

from rlmpc_jax import export, observation, policy

ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

ROOT = pathlib.Path(__file__).resolve().parents[1]
POLICIES = sorted((ROOT / "policies").glob("*.npz"))


def _observations(pol, n=1000, seed=0):
    """n raw observations spread as the policy's training saw them (its normaliser's mean and
    std), plus a few far outside it (saturating the tanh)."""
    rng = np.random.default_rng(seed)
    obs = pol.obs_mean + pol.obs_std * rng.normal(size=(n, observation.OBSERVATION_SIZE))
    obs[:10] *= 20.0
    return obs.astype(np.float32)


@pytest.mark.parametrize("path", POLICIES, ids=[p.stem for p in POLICIES])
def test_every_committed_policy_runs_in_onnx_runtime_as_the_numpy_loader(path, tmp_path):
    assert POLICIES, "no committed policies"
    out = tmp_path / f"{path.stem}.onnx"
    assert export.main([f"policy={path}", f"out={out}"]) == 0
    pol = policy.load_npz(path)
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    obs = _observations(pol)
    action, physical = session.run(None, {"obs": obs})
    expected = pol(obs.astype(np.float64))
    np.testing.assert_allclose(action, expected, atol=1e-5, rtol=0)
    for k in (0, 1, 500, 999):  # NumpyPolicy.to_physical takes one action
        phys = pol.to_physical(expected[k])
        np.testing.assert_allclose(physical[k], np.concatenate([phys.d_alpha, phys.d_accel,
                                                                phys.dq]), atol=1e-5, rtol=1e-6)
    one, _ = session.run(None, {"obs": obs[:1]})  # a batch of one, as a robot runs it
    np.testing.assert_allclose(one, expected[:1], atol=1e-5, rtol=0)
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["obs_layout"] == observation.layout_description()
    assert meta["robot"] == pol.robot and meta["gait"] == pol.gait and meta["task"] == pol.task
    np.testing.assert_allclose(json.loads(meta["action_low"]), pol.action_low)
    assert meta["controller_fingerprint"] == (pol.controller_fingerprint or "absent")
    assert meta["source"] == path.name


def test_a_refused_policy_file_gets_the_loaders_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    with np.load(POLICIES[0]) as data:
        contents = {k: v for k, v in data.items() if k != "obs_std"}
    np.savez(bad, **contents)
    assert export.main([f"policy={bad}", f"out={tmp_path / 'x.onnx'}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("export: ") and "missing keys ['obs_std']" in err
    assert err.count("\n") == 1 and not (tmp_path / "x.onnx").exists()
    assert export.main([f"policy={POLICIES[0]}", "out=x.txt"]) == 2
    assert "expected a .onnx file" in capsys.readouterr().err
