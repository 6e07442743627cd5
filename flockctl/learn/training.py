"""Training: an SB3 agent on the configured control structure, extended by callbacks.

Two entry points, both owning the run's status through ``flockctl.runs.running``:

- ``start(cfg, run)`` trains in a run folder made by ``new_run`` (``create_run`` after
  ``preflight``);
- ``resume(run, overrides)`` continues a run from its newest loadable checkpoint. Every check
  comes first (the run exists, no live process works on it, the config composes, a
  checkpoint loads, there is budget left), so a refused resume changes nothing on disk. Then
  the curve files are cut back to the checkpoint (the rows after it are moved to
  ``*.discarded.csv`` beside them, nothing is deleted), so after any number of interrupts and
  resumes each curve holds every timestep once, from 0.

A run fills ``logs/progress.csv`` (SB3's training curves), ``episodes.csv``, ``evals.csv``,
``best.zip``, ``checkpoints/ckpt_<timesteps>.zip`` (the newest ``train.keep_checkpoints``),
``final.zip`` and, after a final evaluation on the evaluation seeds, ``metrics.json`` and
``episodes/*.mcap``. Timesteps count VecEnv slots: flock-steps under ``central``, drone-steps
under ``shared``. SIGINT or SIGTERM saves a checkpoint and raises ``runs.Interrupted``. A
resumed run restarts the running reward scale of ``train.normalize_reward`` (it only shapes
training, never the reported returns).
"""

from __future__ import annotations

import csv
import shutil
from collections.abc import Callable, Sequence
from contextlib import closing
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import CSVOutputFormat, KVWriter, Logger, make_output_format
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from flockctl.baselines.constant import tuned_gains
from flockctl.baselines.feedback import FeedbackLaw, feedback_reference, tuned_law
from flockctl.config import Config, ConfigError, ConfigSource
from flockctl.envs.vec import make_vec_env
from flockctl.learn.agents import build_model, controller, model_arguments
from flockctl.learn.callbacks import (
    Checkpoints,
    CriticWarmup,
    EpisodeLog,
    Evaluations,
    LiveRollouts,
    PeriodicEval,
    ProgressBar,
    StopOnSignal,
    StopRequest,
    TorchThreads,
)
from flockctl.learn.checkpoint import load_weights, restore, save_checkpoint, save_state
from flockctl.learn.stopping import Ended, Stop, eval_returns, stops
from flockctl.measure.evaluation import EvalResult, Reference, eval_seeds, evaluate, reference
from flockctl.preflight import new_run as new_any_run
from flockctl.preflight import preflight
from flockctl.runs import (
    Interrupted,
    Run,
    RunError,
    Status,
    locked,
    mcap_metadata,
    running,
    save_metrics,
    update_info,
    write_config,
)

if TYPE_CHECKING:
    from flockctl.io.live import LiveView

CURVES = (
    ("logs/progress.csv", "time/total_timesteps"),
    ("episodes.csv", "timesteps"),
    ("evals.csv", "timesteps"),
)
"""The curve files of a training run and the column that holds each row's timesteps."""


@dataclass(frozen=True)
class TrainOutcome:
    """How training ended: its timesteps, where it resumed from, the final evaluation and the
    constant gains it was compared with on the same seeds."""

    config: Config
    timesteps: int
    resumed_from: int | None
    final: EvalResult
    reference: Reference
    stop: Stop
    feedback: Reference | None = None
    """The feedback law of the tune compared with (``against``), when it has one."""
    baseline: Reference | None = None
    """``baseline.gains`` on the same seeds, when the comparison is with a tune."""


def new_run(
    cfg: Config,
    source: ConfigSource | None = None,
    argv: Sequence[str] | None = None,
    root: Path | None = None,
    name: str | None = None,
    pending: bool = False,
) -> Path:
    """The run folder of a training run of ``cfg``, made after ``flockctl.preflight``
    passed (``flockctl.preflight.new_run`` of kind ``train``, for the Python API)."""
    return new_any_run("train", cfg, source, argv, root, name, pending)[0]


def _vec_env(cfg: Config) -> VecEnv:
    env = make_vec_env(cfg)
    if cfg.train.normalize_reward:
        env = VecNormalize(env, norm_obs=False, norm_reward=True, gamma=cfg.agent.gamma)
    return env


def _model(cfg: Config, run: Path, reference: tuple[float, ...] | None = None) -> BaseAlgorithm:
    tb = str(run / "tensorboard") if cfg.train.tensorboard else None
    return build_model(cfg, _vec_env(cfg), tensorboard_log=tb, reference=reference)


def start(
    cfg: Config,
    run: Path,
    against: Path | None = None,
    live: LiveView | None = None,
    rollouts: bool = False,
) -> TrainOutcome:
    """Train ``cfg.agent`` from scratch in ``run`` (made by ``new_run``); the final
    evaluation is compared with ``baseline.gains``, or with a tune run's best gains
    (``against``, its folder or ``best_gains.json``), on the same seeds, and with the tune's
    feedback law when it has one. Under ``agent.init_gains=feedback`` the policy is first
    fitted to that law (``flockctl.learn.imitation``). ``live`` shows the periodic and final
    evaluations as they are flown, and with ``rollouts`` a flock of the rollouts too."""
    gains = _reference_gains(cfg, against)
    law = start_law(cfg, against)
    _ready(live, cfg, rollouts)
    with running(
        run,
        agent_arguments=model_arguments(cfg, _slots(cfg)),
        **({"against": str(against)} if against is not None else {}),
    ) as handle:
        model = _model(cfg, run, gains[0])
        if law is not None:
            from flockctl.learn.imitation import fit_start

            update_info(run, start_fit={"law": law[1], **fit_start(model, cfg, law[0]).as_dict()})
        return _learn(cfg, handle, model, None, gains, against, (live, rollouts))


def live_batches(cfg: Config, rollouts: bool) -> dict[str, int]:
    """The batches a training run's live view takes its flock from, by the setting that
    sizes each: the periodic and the final evaluations, and the rollouts if shown."""
    batches = {"train.eval_episodes": cfg.train.eval_episodes, "eval.episodes": cfg.eval.episodes}
    return batches | ({"train.n_envs": cfg.train.n_envs} if rollouts else {})


def _ready(live: LiveView | None, cfg: Config, rollouts: bool) -> None:
    """The live view checked against the run's batches and its channels advertised, before
    the run starts."""
    if live is not None:
        live.check(live_batches(cfg, rollouts))
        live.ready(cfg)


def start_law(cfg: Config, against: Path | None) -> tuple[FeedbackLaw, str] | None:
    """The feedback law ``agent.init_gains=feedback`` starts at (the tune ``against``'s),
    checked before any work; None under any other start."""
    if cfg.agent.init_gains != "feedback":
        return None
    found = tuned_law(against, cfg) if against is not None else None
    if found is None:
        raise ConfigError(
            "agent.init_gains=feedback starts at a tuned feedback law: give --against a tune "
            "run made with baseline tune --law feedback"
        )
    return found


def check_against(cfg: Config, against: Path) -> None:
    """Refuse a tune ``against`` that cannot serve ``cfg`` (another world, a layout its
    feedback law does not read, numbers that are not a law) before any work."""
    _reference_gains(cfg, against)
    if start_law(cfg, against) is None:  # start_law reads and checks the law it needs
        tuned_law(against, cfg)


def _reference_gains(cfg: Config, against: Path | None) -> tuple[tuple[float, ...], str]:
    if against is None:
        return tuple(cfg.baseline.gains), "baseline.gains"
    return tuned_gains(against, cfg)


@dataclass(frozen=True)
class ResumePlan:
    """A resume that passed every check: the run (its ``run.json`` as read for the checks),
    its new config, the model at ``steps``."""

    run: Run
    cfg: Config
    overrides: tuple[str, ...]
    model: BaseAlgorithm
    steps: int


def plan_resume(run: Path, overrides: Sequence[str] = ()) -> ResumePlan:
    """Every check of a resume, writing nothing: raises a ``UserError`` naming what is wrong."""
    handle = Run.open(run, kind="train")
    info, now = handle.info, handle.status
    if now == Status.RUNNING:
        raise RunError(
            f"{run} is being trained by process {info.pid} on {info.host} (it holds the "
            "run's lock): stop it first"
        )
    cfg = handle.config(overrides)
    preflight(cfg, "train")
    done_at = info.timesteps
    if now == Status.DONE and cfg.train.total_timesteps <= done_at:
        raise RunError(
            f"{run} is done at {done_at:,} timesteps (train.total_timesteps="
            f"{cfg.train.total_timesteps:,}): raise train.total_timesteps to train on"
        )
    t = cfg.train
    if now == Status.DONE and stops(t, eval_returns(run)):
        raise RunError(
            f"{run} is done: it plateaued (train.plateau_patience={t.plateau_patience}, "
            f"train.plateau_tolerance={t.plateau_tolerance:g}); to train on, resume with "
            "train.until=budget, a larger patience or a smaller tolerance"
        )
    model = _model(cfg, run)
    steps = restore(model, run / "checkpoints", cfg)
    return ResumePlan(handle, cfg, tuple(overrides), model, steps)


def resume(
    run: Path,
    overrides: Sequence[str] = (),
    on_ready: Callable[[ResumePlan], None] | None = None,
    against: Path | None = None,
    live: LiveView | None = None,
    rollouts: bool = False,
) -> TrainOutcome:
    """Continue ``run`` from its newest loadable checkpoint, ``overrides`` applied to its
    config; ``on_ready(plan)`` runs once every check passed, before anything is written;
    ``against``, ``live`` and ``rollouts`` as for ``start``."""
    Run.open(run)  # a folder that is a run, before its lock is taken
    with locked(run):  # taken before the checks: a second resume writes nothing
        plan = plan_resume(run, overrides)
        against = against if against is not None else plan.run.info.against
        gains = _reference_gains(plan.cfg, against)
        _ready(live, plan.cfg, rollouts)
        if on_ready is not None:
            on_ready(plan)
        write_config(run, plan.cfg)
        trim_curves(run, plan.steps)
        resumes = [
            *plan.run.info.resumes,
            {
                "from": plan.steps,
                "overrides": list(overrides),
                "at": datetime.now().isoformat(timespec="seconds"),
            },
        ]
        with running(
            run, resumes=resumes, agent_arguments=model_arguments(plan.cfg, _slots(plan.cfg))
        ) as handle:
            return _learn(
                plan.cfg, handle, plan.model, plan.steps, gains, against, (live, rollouts)
            )


def restart(run: Path, overrides: Sequence[str] = (), against: Path | None = None) -> TrainOutcome:
    """Train ``run`` again from step 0 (a trial that never reached a checkpoint): its config
    with ``overrides``, the curves it wrote set aside, under its lock."""
    with locked(run):
        cfg = Run.open(run).config(overrides)
        write_config(run, cfg)
        trim_curves(run, -1)  # every row, step 0's evaluation included: it is made again
        set_aside_best(run)
        return start(cfg, run, against=against)


BEST = ("best.zip", "best.json", "evals/best")
"""What the periodic evaluations keep of the best policy so far."""


def set_aside_best(run: Path) -> None:
    """Move the best policy of an attempt that starts again from 0 to ``*.discarded`` beside
    it: the new attempt's step-0 evaluation starts the selection afresh."""
    for name in BEST:
        path = run / name
        if not path.exists():
            continue
        aside = path.with_name(f"{path.stem}.discarded{path.suffix}")
        if aside.is_dir():  # an earlier attempt's
            shutil.rmtree(aside)
        path.replace(aside)


def _slots(cfg: Config) -> int:
    n = cfg.env.n_drones if cfg.env.control == "shared" else 1
    return cfg.train.n_envs * n


class _AppendingCSV(CSVOutputFormat):
    """SB3's CSV logger continuing an existing file (its own truncates it on open)."""

    def __init__(self, filename: str) -> None:
        path = Path(filename)
        exists = path.is_file() and path.stat().st_size > 0
        self.file = path.open("r+" if exists else "w+")
        header = self.file.readline().strip() if exists else ""
        self.keys = header.split(",") if header else []
        self.file.seek(0, 2)  # append after the rows already there
        self.separator = ","
        self.quotechar = '"'


def trim_curves(run: Path, steps: int) -> None:
    """Cut every curve file back to the rows at or before ``steps``; the rows after it (a
    stretch that will be trained again) move to ``<name>.discarded.csv`` beside the file."""
    for name, column in CURVES:
        path = run / name
        if not path.is_file():
            continue
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
        if not rows or column not in rows[0]:
            continue
        k = rows[0].index(column)
        keep = [r for r in rows[1:] if r and r[k] and float(r[k]) <= steps]
        dropped = [r for r in rows[1:] if r and r not in keep]
        if dropped:
            side = path.with_name(path.stem + ".discarded.csv")
            new_side = not side.exists()
            with side.open("a", newline="") as f:
                w = csv.writer(f)
                if new_side:
                    w.writerow(rows[0])
                w.writerows(dropped)
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            csv.writer(f).writerows([rows[0], *keep])
        tmp.replace(path)


def _logger(cfg: Config, run: Path) -> Logger:
    (run / "logs").mkdir(parents=True, exist_ok=True)
    formats: list[KVWriter] = [_AppendingCSV(str(run / "logs" / "progress.csv"))]
    if cfg.train.tensorboard:
        formats.append(make_output_format("tensorboard", str(run / "tensorboard")))
    return Logger(str(run / "logs"), formats)


def _selection(
    chosen: str, timesteps: int, evaluations: Evaluations, final: EvalResult
) -> dict[str, object]:
    """Which policy the final evaluation measured, and how it scored where it was chosen (the
    periodic seeds) beside where it was measured (the evaluation seeds, fresh to it)."""
    best = chosen == "best.zip" and evaluations.best_at is not None
    return {
        "checkpoint": chosen,
        "timesteps": evaluations.best_at if best else timesteps,
        "selection_return": evaluations.best if best else None,
        "selection_episodes": len(evaluations.seeds),
        "fresh_return": final.mean("return"),
        "fresh_episodes": len(final.rows),
    }


def _learn(
    cfg: Config,
    handle: Run,
    model: BaseAlgorithm,
    resumed_from: int | None,
    against: tuple[tuple[float, ...], str],
    tune: Path | None = None,
    live: tuple[LiveView | None, bool] = (None, False),
) -> TrainOutcome:
    """The learning loop with its callbacks, then ``final.zip`` and the final evaluation
    beside the constant gains ``against`` (gains, where they came from) on the same seeds;
    ``live``: the live view, if any, and whether it shows the rollouts. ``handle`` is the run
    as ``running`` read it."""
    run = handle.path
    logger = _logger(cfg, run)
    model.set_logger(logger)
    meta = mcap_metadata(handle, cfg)
    history = eval_returns(run) if resumed_from is not None else ()
    view, rollouts = live
    if view is not None:
        view.wait_for_viewer()  # before the learning loop, where a signal is only recorded
    evaluations = Evaluations(cfg, run, meta, history, view)
    with closing(logger), StopRequest() as stop:  # closing: the curve files, however it ends
        cbs: list[BaseCallback] = [
            EpisodeLog(run / "episodes.csv"),
            PeriodicEval(evaluations),
            Checkpoints(cfg, run / "checkpoints"),
            StopOnSignal(stop),
            *([LiveRollouts(view, cfg)] if view is not None and rollouts else []),
            TorchThreads(cfg.agent.torch_threads),  # last: after the evaluations' simulator
        ]
        if cfg.train.critic_warmup > 0:
            cbs.append(CriticWarmup(cfg.train.critic_warmup))
        if cfg.train.progress:
            cbs.append(ProgressBar(cfg.train.total_timesteps, evaluations))
        remaining = max(cfg.train.total_timesteps - model.num_timesteps, 0)
        with stop.soft():
            if resumed_from is None:  # the start is a candidate: best.zip when none beats it
                evaluations.evaluate(model)
            if evaluations.plateaued():  # a resumed run stopped by its rule before the save
                evaluations.plateau_at, remaining = int(model.num_timesteps), 0
            if remaining and not stop.requested:
                model.learn(
                    remaining, callback=CallbackList(cbs), reset_num_timesteps=resumed_from is None
                )
        # A second signal (a killed sweep's worker can get two) is only recorded while the
        # checkpoint the first one asked for is written: raised mid-write it cut the zip and
        # ended the run `failed`.
        with stop.soft():
            save_state(model, run / "checkpoints", cfg)
            update_info(run, timesteps=int(model.num_timesteps))
        if stop.requested:
            raise Interrupted(
                f"interrupted at {model.num_timesteps:,} timesteps; checkpoint saved. "
                f"Continue with: flockctl train --resume {run}"
            )
        save_checkpoint(model, run / "final.zip", cfg)
        if evaluations.last_at != model.num_timesteps:  # the last weights are a candidate too
            evaluations.evaluate(model)
        chosen = f"{cfg.train.final_checkpoint}.zip"
        if chosen != "final.zip":
            load_weights(model, run / chosen, cfg)
        record = run / "episodes" if cfg.eval.record_mcap else None
        final = evaluate(
            cfg,
            controller(model, cfg, cfg.eval.deterministic),
            eval_seeds(cfg),
            record_dir=record,
            record=cfg.eval.record_episodes,
            metadata=meta,
            observer=view.watch(cfg) if view is not None else None,
        )
        ref = reference(cfg, final, against[0], against[1])
        above = feedback_reference(cfg, final, tune)
        base = reference(cfg, final, cfg.baseline.gains) if tune is not None else None
        higher: dict[str, Any] = {"feedback": above.as_dict()} if above is not None else {}
        if base is not None:
            higher["baseline_reference"] = base.as_dict()
        ended: Ended = "cap" if evaluations.plateau_at is None else "plateau"
        ending = Stop.of(cfg.train, evaluations.returns, model.num_timesteps, ended)
        save_metrics(
            handle,
            f"{cfg.experiment}/{cfg.agent.algo} {chosen}",
            final,
            checkpoint=chosen,
            timesteps=model.num_timesteps,
            deterministic=cfg.eval.deterministic,
            selection=_selection(chosen, model.num_timesteps, evaluations, final),
            reference=ref.as_dict(),
            stop=ending.as_dict(),
            **higher,
        )
    return TrainOutcome(
        cfg, int(model.num_timesteps), resumed_from, final, ref, ending, above, base
    )
