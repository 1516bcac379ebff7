"""What a training says and records as it goes: progress.csv (its columns and the rewritten file on
resume), state.json, the TensorBoard log, and one line per evaluation."""
from __future__ import annotations

import csv
import io
import json
import pathlib
import time
from typing import TYPE_CHECKING

import numpy as np

from rlmpc_jax import files

if TYPE_CHECKING:  # an annotation only: run_dir imports this module
    from rlmpc_jax.train.run_dir import Resume


# The env's reward terms (envs.rewards.TERMS, RewardWeights' fields; not imported here: this
# module loads before JAX), logged as metrics["reward/<name>"]: their episode sums go to
# progress.csv as eval_reward_<name> (mean over the evaluation's episodes) and
# train_reward_<name> (the training rollouts' finished episodes).
REWARD_TERMS = ("survival", "velocity", "energy", "height", "orientation", "termination")
PROGRESS_COLUMNS = ["step", "wall_s", "steps_per_s", "eval_reward", "eval_reward_std",
                    "eval_vel_error", "eval_survival", "train_steps_per_s", "eval_s",
                    "train_reward", "train_vel_error", "train_episode_s", "nonfinite_resets",
                    *(f"eval_reward_{name}" for name in REWARD_TERMS),
                    *(f"train_reward_{name}" for name in REWARD_TERMS)]


def reward_terms(metrics: dict, prefix: str) -> dict:
    """{name: float} of each reward term's episode sum in Brax's progress metrics, nan where
    absent. prefix: "eval/episode_" (the evaluation's) or "episode/" (the training
    episodes')."""
    return {name: float(metrics.get(f"{prefix}reward/{name}", np.nan)) for name in REWARD_TERMS}


def _terms_text(terms: dict) -> str:
    return ", ".join(f"{name} {terms[name]:+.2f}" for name in REWARD_TERMS)


def _open_progress_csv(path: pathlib.Path, keep_below: int | None = None):
    """progress.csv for appending, its header always written (and flushed) first. A file from an
    older version (fewer columns) is rewritten with today's header, its rows padded with empty
    fields. keep_below (a resume from the checkpoint at that step): rows from that step on are
    dropped (the resumed run writes them again), so that no step has two rows. A file that a
    kill left without its last newline (a cut-off row, a NUL tail) is rewritten from its whole
    rows, so the next row never lands on a damaged line."""
    rows, damaged = [], False
    if path.is_file():
        raw = path.read_bytes()
        text = raw.replace(b"\0", b"")
        clean_end = not text or text.endswith(b"\n")
        damaged = text != raw or not clean_end
        lines = text.decode("utf-8", errors="replace").splitlines(keepends=True)
        if not clean_end and lines:
            lines = lines[:-1]  # the cut-off row
        rows = [r for r in csv.reader(lines) if r]
    header = rows[0] if rows and rows[0] and rows[0][0] == "step" else PROGRESS_COLUMNS
    body = rows[1:] if rows and rows[0] is header else rows
    kept = []
    for row in body:
        by_name = dict(zip(header, row))
        try:
            step = int(float(by_name.get("step", "")))
        except ValueError:
            continue  # a row cut off by a kill
        if keep_below is None or step < keep_below:
            kept.append([by_name.get(c, "") for c in PROGRESS_COLUMNS])
    if not rows or header != PROGRESS_COLUMNS or len(kept) != len(body) or damaged:
        text = io.StringIO(newline="")
        writer = csv.writer(text)
        writer.writerow(PROGRESS_COLUMNS)
        writer.writerows(kept)
        files.write_atomic(path, text.getvalue())
    return path.open("a", newline="")


def fmt_time(seconds: float) -> str:
    seconds = max(0, int(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def _known(value: float, fmt: str, unit: str = "") -> str:
    """value formatted, or "-" where it is not known (yet)."""
    return f"{value:{fmt}}{unit}" if value is not None and np.isfinite(value) else "-"


def progress_line(global_step: int, total_steps: int, elapsed: float, rate: float,
                  train_sps: float, eval_metrics: dict | None, training: dict, eta: float) -> str:
    """One progress line, every field named; "-" for a value not known yet (the first row has
    no steps/s, the first epoch's ETA comes after it). eval_metrics: {reward, reward_std,
    vel_error, survival, seconds, and optionally terms: {name: episode sum}}, None when no
    evaluation ran. training: {reward, vel_error, episode_s, nonfinite, and optionally
    reward/<name>} of the training episodes. The reward terms shown are the evaluation's, else
    the training episodes'."""
    parts = [f"[train] step {global_step:,d}/{total_steps:,d} "
             f"({100.0 * global_step / total_steps:.1f}%)",
             f"elapsed {fmt_time(elapsed)}",
             f"steps/s {_known(rate, '.0f')} (training epoch alone {_known(train_sps, '.0f')})"]
    if eval_metrics is None:
        parts.append("eval -")
    else:
        e = eval_metrics
        parts.append(f"eval reward {_known(e['reward'], '.2f')} ± "
                     f"{_known(e['reward_std'], '.2f')}, "
                     f"vel err {_known(e['vel_error'], '.3f', ' m/s')}, "
                     f"survival {_known(e['survival'], '.2f')}, "
                     f"eval time {_known(e['seconds'], '.1f', ' s')}")
    if np.isfinite(training["reward"]):
        text = (f"training episodes reward {training['reward']:.2f}, vel err "
                f"{_known(training['vel_error'], '.3f', ' m/s')}, length "
                f"{_known(training['episode_s'], '.2f', ' s')}")
        if training["nonfinite"] > 0:
            text += f", non-finite resets {100 * training['nonfinite']:.1f} %"
        parts.append(text)
    else:
        parts.append("training episodes -")
    terms = (eval_metrics or {}).get("terms", {})
    source = "eval"
    if not all(np.isfinite(terms.get(name, np.nan)) for name in REWARD_TERMS):
        terms = {name: training.get(f"reward/{name}", np.nan) for name in REWARD_TERMS}
        source = "training episodes"
    if all(np.isfinite(terms[name]) for name in REWARD_TERMS):
        parts.append(f"reward terms ({source}) {_terms_text(terms)}")
    parts.append(f"ETA {fmt_time(eta) if eta is not None and np.isfinite(eta) else '-'}")
    return "  |  ".join(parts)


class RunLog:
    """The run's outputs while it trains: progress.csv, TensorBoard (if installed), state.json
    and the progress line. `progress` is Brax's progress_fn."""

    def __init__(self, cfg, out: pathlib.Path, env, resume: Resume, episode_length: int,
                 init_policy: str = ""):
        self.cfg, self.out, self.env, self.resume = cfg, out, env, resume
        self.episode_length = episode_length
        self.init_policy = init_policy  # the provenance of the policy started from, or ""
        self.state_file = out / "state.json"
        # Without evaluations a resumed run writes no row at its first step: the first run's is
        # kept.
        keep_below = (None if resume.restore is None
                      else resume.done_steps + (0 if cfg.ppo.run_evals else 1))
        self.csv_file = _open_progress_csv(out / "progress.csv", keep_below=keep_below)
        self.writer = csv.writer(self.csv_file)
        try:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(out / "tb"))
        except ImportError:  # TensorBoard logging is optional
            self.tb = None
        self.start = time.perf_counter()
        self.last = {"step": resume.done_steps, "time": self.start, "rows": 0}
        # Training-episode metrics arrive between epochs (Brax's episode logger, every training
        # step); the latest are written with the next epoch's row.
        # nonfinite: the fraction of those episodes that ended on a fault (a NaN/inf action,
        # state or reward: the env resets it as a fall with the fall penalty).
        self.training_episodes = {"reward": np.nan, "vel_error": np.nan, "episode_s": np.nan,
                                  "nonfinite": np.nan,
                                  **{f"reward/{n}": np.nan for n in REWARD_TERMS}}
        if resume.exact:  # the restored step's row is written again, with its training episodes
            self.training_episodes.update(
                {k: float(v) for k, v in resume.record.get("training_episodes", {}).items()
                 if k in self.training_episodes})

    def wall(self) -> float:
        """The run's wall-clock so far (s), the time before a resume included."""
        return self.resume.wall_before + time.perf_counter() - self.start

    def announce(self, message: str) -> None:
        print(f"[train] {message}  (at {fmt_time(time.perf_counter() - self.start)})",
              flush=True)

    def _training_episodes(self, metrics: dict) -> None:
        if "episode/sum_reward" in metrics:  # absent until a training episode has finished
            length = max(float(metrics["episode/length"]), 1e-9)
            self.training_episodes.update(
                reward=float(metrics["episode/sum_reward"]),
                vel_error=float(metrics.get("episode/vel_error", np.nan)) / length,
                episode_s=length * self.env.controller.mpc.dt,
                nonfinite=float(metrics.get("episode/nonfinite", np.nan)))
            self.training_episodes.update({f"reward/{name}": value for name, value
                                           in reward_terms(metrics, "episode/").items()})

    def progress(self, step, metrics) -> None:
        """Brax's progress_fn: training-episode metrics are kept for the next row; an epoch's
        metrics give a progress line, a CSV row, TensorBoard scalars and state.json."""
        if any(k.startswith("episode/") for k in metrics):
            self._training_episodes(metrics)
            return
        cfg, last, episode_length = self.cfg, self.last, self.episode_length
        now = time.perf_counter()
        global_step = int(step)  # the loop counts the run's global steps, a resume's included
        first_row = last["rows"] == 0
        rate = (np.nan if first_row
                else (global_step - last["step"]) / max(now - last["time"], 1e-9))
        overall = (global_step - self.resume.done_steps) / max(now - self.start, 1e-9)
        eta = (cfg.total_steps - global_step) / overall if overall > 0 else np.nan
        reward = float(metrics.get("eval/episode_reward", np.nan))
        reward_std = float(metrics.get("eval/episode_reward_std", np.nan))
        vel_error = float(metrics.get("eval/episode_vel_error", np.nan)) / episode_length
        survival = float(metrics.get("eval/episode_survival", np.nan)) / episode_length
        # Where the time goes: the steps/s of the training epoch alone, and the evaluation's s.
        train_sps = float(metrics.get("training/sps", np.nan))
        eval_s = float(metrics.get("eval/epoch_eval_time", np.nan))
        wall = self.resume.wall_before + now - self.start
        tr = self.training_episodes
        evaluated = "eval/episode_reward" in metrics
        eval_terms = reward_terms(metrics, "eval/episode_")
        print(progress_line(global_step, int(cfg.total_steps), wall, rate, train_sps,
                            {"reward": reward, "reward_std": reward_std, "vel_error": vel_error,
                             "survival": survival, "seconds": eval_s,
                             "terms": eval_terms} if evaluated else None,
                            tr, eta), flush=True)
        self.writer.writerow([global_step, f"{wall:.1f}", f"{0.0 if first_row else rate:.1f}",
                              reward, reward_std, vel_error, survival, f"{train_sps:.1f}",
                              f"{eval_s:.2f}", tr["reward"], tr["vel_error"], tr["episode_s"],
                              tr["nonfinite"], *(eval_terms[n] for n in REWARD_TERMS),
                              *(tr[f"reward/{n}"] for n in REWARD_TERMS)])
        self.csv_file.flush()
        if self.tb is not None:
            scalars = (("eval/episode_reward", reward), ("eval/vel_error", vel_error),
                       ("eval/survival", survival), ("train/steps_per_s", rate),
                       ("train/epoch_steps_per_s", train_sps), ("eval/seconds", eval_s),
                       ("train/episode_reward", tr["reward"]),
                       ("train/vel_error", tr["vel_error"]),
                       ("train/episode_s", tr["episode_s"]),
                       *((f"eval/reward/{n}", eval_terms[n]) for n in REWARD_TERMS),
                       *((f"train/reward/{n}", tr[f"reward/{n}"]) for n in REWARD_TERMS))
            for name, value in scalars:
                if np.isfinite(value):
                    self.tb.add_scalar(name, value, global_step)
            self.tb.flush()
        self.write_state(global_step, wall)
        last.update(step=global_step, time=now, rows=last["rows"] + 1)

    def write_state(self, global_step: int, wall: float) -> None:
        import jax

        files.write_atomic(self.state_file, json.dumps(
            {"steps": global_step, "wall_s": wall, "total_steps": int(self.cfg.total_steps),
             "epoch_steps": self.resume.first_epoch_steps,
             "device": jax.devices()[0].device_kind,
             **({"init_policy": self.init_policy} if self.init_policy else {})}))

    def close(self) -> None:
        self.csv_file.close()
        if self.tb is not None:
            self.tb.close()
