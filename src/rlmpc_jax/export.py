"""A policy as ONNX, for a robot's own stack (C++ on the robot's computer, ROS 2 nodes):

    python -m rlmpc_jax.export policy=policies/a1_turning.npz out=a1_turning.onnx

The graph takes the raw observation, float32 `obs` (batch, OBSERVATION_SIZE) (the history of
`observation.HISTORY` frames, newest first, `observation.layout_description()`), and returns
`action` (batch, 18), exactly what `policy.load_npz(path)(obs)` returns (the normaliser, the
tanh MLP and the output squashing, computed in float64 inside the graph as the numpy loader
does; the weights are stored as the .npz's float32), and `physical_action` (batch, 18),
`NumpyPolicy.to_physical` of it: [Δα (3, rad/s²), Δa (3, m/s²), Δq (12, rad)] in the task's
bounds. The model's metadata carries the observation
layout, the action bounds and meaning, the gait, the robot, the task and every provenance key
the `.npz` has (`policy.PROVENANCE_KEYS`), so a robot-side loader can refuse a mismatch.

Built with the `onnx` package's own graph helpers (the `onnx` extra): the policy is a plain MLP
whose weights are in the `.npz`, so the graph is written node by node, without tracing JAX.
`tests/test_export.py` runs every committed policy's graph in ONNX Runtime against the numpy
loader. A refused policy file gets the loader's one-line error.
"""
from __future__ import annotations

import dataclasses
import json
import pathlib
import sys

import numpy as np

from rlmpc_jax import cli, files, observation, policy

OPSET = 17
ACTION_MEANING = ("d_alpha_x,d_alpha_y,d_alpha_z (rad/s^2, trunk angular acceleration added to "
                  "the MPC's dynamics); d_accel_x,d_accel_y,d_accel_z (m/s^2, linear); "
                  "dq_0..dq_11 (rad, swing-leg joint offsets, FR FL RR RL x hip thigh calf)")


def metadata(pol: policy.NumpyPolicy, source: str) -> dict[str, str]:
    """The ONNX model's metadata_props: layout, bounds, meaning, robot and provenance."""
    meta = {"source": source, "obs_layout": observation.layout_description(),
            "observation_size": str(observation.OBSERVATION_SIZE),
            "action_low": json.dumps([float(v) for v in pol.action_low]),
            "action_high": json.dumps([float(v) for v in pol.action_high]),
            "action_meaning": ACTION_MEANING, "output": pol.output,
            "outputs": "action: normalised in [-1, 1], as policy.load_npz(path)(obs); "
                       "physical_action: low + (action + 1) / 2 * (high - low)",
            "robot": pol.robot, "gait": pol.gait, "task": pol.task,
            "train_steps": str(pol.train_steps), "twin": pol.twin,
            "ground_from_stance_feet": str(pol.ground_from_stance_feet).lower(),
            "swing_height": "unknown" if pol.swing_height is None else str(pol.swing_height),
            "controller_fingerprint": pol.controller_fingerprint or "absent"}
    for key in ("estimator", "randomization", "git_revision", "card"):
        meta[key] = str(getattr(pol, key))
    return meta


def to_onnx(pol: policy.NumpyPolicy, source: str = ""):
    """The `onnx.ModelProto` of a loaded policy (see the module docstring)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    inits, nodes = [], []

    def const(name: str, value) -> str:
        """A float64 constant: stored as float32 where that is exact (the .npz's weights are
        float32), cast to float64 in the graph; else stored as float64."""
        value = np.asarray(value, np.float64)
        single = value.astype(np.float32)
        if np.array_equal(single.astype(np.float64), value):
            inits.append(numpy_helper.from_array(single, name + "_f32"))
            nodes.append(helper.make_node("Cast", [name + "_f32"], [name],
                                          to=TensorProto.DOUBLE))
        else:
            inits.append(numpy_helper.from_array(value, name))
        return name

    nodes.append(helper.make_node("Cast", ["obs"], ["obs64"], to=TensorProto.DOUBLE))
    nodes.append(helper.make_node("Sub", ["obs64", const("obs_mean", pol.obs_mean)], ["centred"]))
    nodes.append(helper.make_node("Div", ["centred", const("obs_std", pol.obs_std)], ["x0"]))
    x = "x0"
    last = len(pol.kernels) - 1
    for i, (w, b) in enumerate(zip(pol.kernels, pol.biases)):
        nodes.append(helper.make_node("MatMul", [x, const(f"layer_{i}_kernel", w)], [f"mm{i}"]))
        nodes.append(helper.make_node("Add", [f"mm{i}", const(f"layer_{i}_bias", b)], [f"z{i}"]))
        x = f"z{i}"
        if i < last:
            nodes.append(helper.make_node("Tanh", [x], [f"h{i}"]))
            x = f"h{i}"
    if pol.output == "tanh":
        nodes.append(helper.make_node("Tanh", [x], ["action64"]))
    else:
        nodes.append(helper.make_node("Clip", [x, const("minus_one", -1.0), const("one", 1.0)],
                                      ["action64"]))
    half_span = 0.5 * (pol.action_high - pol.action_low)
    nodes.append(helper.make_node("Add", ["action64", const("one_", 1.0)], ["shifted"]))
    nodes.append(helper.make_node("Mul", ["shifted", const("half_span", half_span)], ["scaled"]))
    nodes.append(helper.make_node("Add", ["scaled", const("action_low", pol.action_low)],
                                  ["physical64"]))
    nodes.append(helper.make_node("Cast", ["action64"], ["action"], to=TensorProto.FLOAT))
    nodes.append(helper.make_node("Cast", ["physical64"], ["physical_action"],
                                  to=TensorProto.FLOAT))
    size, acts = observation.OBSERVATION_SIZE, pol.action_low.shape[0]
    graph = helper.make_graph(
        nodes, f"rlmpc_{pol.robot}_{pol.task}",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", size])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", acts]),
         helper.make_tensor_value_info("physical_action", TensorProto.FLOAT, ["batch", acts])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="rlmpc_jax.export")
    model.ir_version = min(model.ir_version, 9)  # readable by ONNX Runtime releases from 1.16
    helper.set_model_props(model, metadata(pol, source))
    onnx.checker.check_model(model)
    return model


def export(policy_path, out) -> pathlib.Path:
    """Loads `policy_path` (PolicyFileError if refused) and writes its ONNX graph to `out`."""
    pol = policy.load_npz(policy_path)
    model = to_onnx(pol, source=pathlib.Path(policy_path).name)
    return files.write_atomic(out, model.SerializeToString())


@dataclasses.dataclass(frozen=True)
class ExportArgs:
    """`python -m rlmpc_jax.export` arguments."""

    policy: str = cli.arg("policies/a1_turning.npz", cli.Path(".npz"),
                          help="the exported policy (.npz) to convert")
    out: str | None = cli.arg(None, cli.Path(".onnx", output=True),
                              help="where to write the ONNX graph (default: the policy's path, "
                                   ".onnx)")

    def __post_init__(self):
        cli.check_fields(self)


def main(argv=None) -> int:
    """`python -m rlmpc_jax.export policy=... out=...`: 0; 2 a bad argument or policy file."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = cli.parse(argv, ExportArgs)
    except ValueError as err:
        print(f"export: {err}", file=sys.stderr)
        return 2
    try:
        import onnx  # noqa: F401
    except ImportError:
        print("export: the onnx package is not installed (pip install -e '.[onnx]')",
              file=sys.stderr)
        return 2
    out = args.out or str(pathlib.Path(args.policy).with_suffix(".onnx"))
    try:
        files.check_writable(out, "out")  # the default's folder (a given out= is checked above)
        written = export(args.policy, out)
    except (policy.PolicyFileError, ValueError) as err:
        print(f"export: {err}", file=sys.stderr)
        return 2
    print(f"wrote {written} ({written.stat().st_size} bytes): obs (batch, "
          f"{observation.OBSERVATION_SIZE}) float32 -> action, physical_action (batch, 18)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
