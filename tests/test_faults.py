"""Fault injection: bad, damaged and diverged files and values give one clear line, the right
exit code, and lose nothing (reliability: docs/reliability.md lists every probe)."""
import numpy as np
import pytest

from rlmpc_jax import policy


def _arrays(path):
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


@pytest.fixture
def good_policy(tmp_path, constant_policy):
    path = tmp_path / "good.npz"
    constant_policy(path, np.zeros(18))
    return path


# --- policy files -------------------------------------------------------------------------------
@pytest.mark.parametrize("content, message", [
    (b"", "the file is empty (0 bytes)"),
    (b"not a zip at all", "not a .npz archive (it starts with b'not '"),
    (b"PK\x03\x04garbage after a zip header", "damaged .npz archive (BadZipFile"),
])
def test_corrupt_policy_file_is_one_line(tmp_path, content, message):
    path = tmp_path / "bad.npz"
    path.write_bytes(content)
    with pytest.raises(policy.PolicyFileError, match=message.replace("(", r"\(").replace(")", r"\)")) as err:
        policy.load_npz(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_truncated_policy_file_is_one_line(tmp_path, good_policy):
    path = tmp_path / "truncated.npz"
    data = good_policy.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(policy.PolicyFileError, match="damaged .npz archive"):
        policy.load_npz(path)


@pytest.mark.parametrize("key, change, message", [
    ("layer_1_bias", lambda a: np.where(np.arange(a.size) == 3, np.nan, a), "layer_1_bias has 1 non-finite"),
    ("layer_0_kernel", lambda a: a + np.inf, "layer_0_kernel has .* non-finite"),
    ("obs_mean", lambda a: a * np.nan, "obs_mean has .* non-finite"),
    ("obs_std", lambda a: a * np.inf, "obs_std has .* non-finite"),
    ("action_high", lambda a: a * np.nan, "action_high has 18 non-finite"),
    ("action_low", lambda a: -a * 0 + 2.0, r"action bound 0: low 2 >= high 1; need low < high"),
    ("action_high", lambda a: np.full_like(a, 1e6), r"Δα bound 1e\+06 outside the allowed \[-100, 100\]"),
])
def test_policy_with_bad_arrays_is_refused(tmp_path, good_policy, key, change, message):
    arrays = _arrays(good_policy)
    arrays[key] = change(arrays[key]).astype(arrays[key].dtype)
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(policy.PolicyFileError, match=message):
        policy.load_npz(path)
    policy.load_npz(good_policy)  # the untouched file loads
