"""The CPU deployment loop: MuJoCo (C) at 1 kHz, the controller as a robot's computer runs it.

    python -m rlmpc_jax.deploy robot=a1 gait=trot vx=1.0 duration=20 qp=piqp estimator=truth \
        out=summary.json log=timeseries.npz
    python -m rlmpc_jax.deploy robot=a1 commands=profile.csv duration=15   # a command profile:
        # CSV t,vx,vy,yaw_rate (held until the next row), instead of vx/vy/yaw_rate and their ramp

    python -m rlmpc_jax.deploy gait=flying_trot yaw_rate=7 ramp_s=3.5 draw=turning seed=3
        # seed 3 of the turning scenario's randomised conditions (rlmpc_jax.conditions): friction,
        # start pose and joint noise, gait start phase, pushes; the summary records the draw

Every sim step: sensors -> estimator -> leg control (jitted JAX, the same code MJX training
vmaps). Every 30th step, first: observation -> policy (numpy) -> Δα, Δa, Δq, and the MPC with the
chosen QP backend (PIQP, or the ADMM of training, `controller.MPC_ADMM`). The payload is
welded to the trunk in the simulation only; the controller knows nothing of it.

The package, a concept a module (lower ones first; each imports only those above it):
  args     DeployArgs, the command profile, the twin's keys, parse_args
  sim      the MuJoCo C scene, sensors, contacts, the fall test
  loop     the controller between MuJoCo steps (the jitted tick and leg control), StepInfo
  record   the 50 Hz series, the progress line, the summary, the files
  episode  one run from its arguments to its summary (`run`), and `main`
"""
from __future__ import annotations

from rlmpc_jax.deploy.args import (  # noqa: F401
    ARG_RULES,
    COMMAND_COLUMNS,
    DEFAULT_FRICTION,
    DEFAULT_SWING_HEIGHT,
    GROUPS,
    MESSAGES,
    QP_BACKENDS,
    DeployArgs,
    command_at,
    command_line,
    load_command_profile,
    parse_args,
    run_twin,
    twin_keys,
)
from rlmpc_jax.deploy.episode import (  # noqa: F401
    EXIT_FAULT,
    _run_conditions,
    main,
    run,
)
from rlmpc_jax.deploy.loop import (  # noqa: F401
    LOG_SHAPES,
    Loop,
    PolicyStep,
    StepInfo,
    with_policy,
)
from rlmpc_jax.deploy.record import (  # noqa: F401
    Progress,
    Recorder,
    command_table,
    plot_write,
    summarize,
    summary_window_start,
    video_setup,
    video_write,
    write_outputs,
)
from rlmpc_jax.deploy.sim import (  # noqa: F401
    IMU_SENSORS,
    Sim,
    build_sim,
    fall_reason,
    foot_contacts,
    heading_velocity,
    moving_average,
    read_contact_sensors,
    read_sensors,
    trunk_attitude,
)
