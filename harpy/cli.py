"""The harpy command line.

User mistakes (a bad file, a bad parameter, an unknown name, a bad option, a bad
``HARPY_KERNELS``) print one line saying what is wrong and what to do, and exit with status
2; they never show a traceback. Output paths are checked before any work starts
(``harpy.sim.outputs``); a disk that fills up while a command writes is one line too, and
status 1. Ctrl-C or SIGTERM stops a walk at its next sample and writes what it simulated;
every command interrupted prints one line and exits with status 130. Output piped to a
reader that stops early (``harpy info | head``) ends the command quietly, as in Unix tools.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import signal
import sys
from typing import TYPE_CHECKING, NamedTuple

from harpy.errors import HarpyError, InputError, OutputError

if TYPE_CHECKING:  # the commands import what they use when they run
    from harpy.campaign.sample import CampaignRow
    from harpy.control.gait import Gait
    from harpy.control.gait_library import GaitLibrary
    from harpy.dynamics.robot import Robot
    from harpy.sim.walk import Push, WalkOptions

DESCRIPTION = ("Thruster-assisted walking of the planar biped Harpy: walk, design and check"
               " gaits, compare SS controllers, inspect the model.")
INTERRUPTED = 130  # the shell's status for a command ended by SIGINT


class UserInterruptError(Exception):
    """The user stopped the command; the message says what was kept."""


class _Parser(argparse.ArgumentParser):
    """argparse, with its usage errors on one line like every other mistake."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def parse_push(spec: str) -> Push:
    """The push of ``--push``: from ``impulse=0.2,at=1.0`` or
    ``force=3,duration=0.1,step=2,phase=0.3,angle=0``."""
    from harpy.sim.walk import Push

    fields: dict[str, float] = {}
    for item in spec.split(","):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in ("impulse", "force", "angle", "at", "step", "phase",
                                  "duration"):
            raise InputError(
                f"bad push {spec!r}: write key=value pairs from impulse (N s) or force (N),"
                " angle (deg), at (s) or step and phase, duration (s); e.g."
                " 'impulse=0.2,at=1.0' or 'force=3,duration=0.1,step=2,phase=0.3'")
        if key in fields:
            raise InputError(f"bad push {spec!r}: {key} is given twice")
        try:
            fields[key] = float(value)
        except ValueError:
            raise InputError(f"bad push {spec!r}: {key}={value!r} is not a number") from None
        if not math.isfinite(fields[key]):
            raise InputError(f"bad push {spec!r}: {key}={value!r} is not finite")
    if "step" in fields and not fields["step"].is_integer():
        raise InputError(f"bad push {spec!r}: step={fields['step']:g} is not a whole"
                         " number; steps count 0, 1, 2, ...")
    kinds = [k for k in ("impulse", "force") if k in fields]
    if len(kinds) != 1:
        raise InputError(f"bad push {spec!r}: give exactly one of impulse=N_s or force=N")
    timed_by_step = "step" in fields or "phase" in fields
    if "at" in fields and timed_by_step:
        raise InputError(f"bad push {spec!r}: time it with at=SECONDS or with step=K and"
                         " phase=S (0 to 1), not both")
    if "at" not in fields and not timed_by_step:
        raise InputError(f"bad push {spec!r}: say when: add at=SECONDS or step=K,phase=S"
                         " (0 to 1), e.g. 'impulse=0.2,step=1,phase=0.3'")
    if ("step" in fields) != ("phase" in fields):
        raise InputError(f"bad push {spec!r}: step and phase go together")
    push = Push(kind=kinds[0], magnitude=fields[kinds[0]], angle=fields.get("angle", 0.0),
               at=fields.get("at"),
               step=int(fields["step"]) if "step" in fields else None,
               phase=fields.get("phase"), duration=fields.get("duration", 0.1))
    if push.duration <= 0:
        raise InputError(f"bad push {spec!r}: duration must be positive")
    return push


def _load_params(path: str | None):
    from harpy.params import Parameters

    return Parameters.from_toml(path) if path is not None else Parameters()


# The signals that stop a command: Ctrl-C, and SIGTERM (``kill``, a batch system's end of
# a job), which does what Ctrl-C does.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _StopOnInterrupt:
    """While active, the first Ctrl-C (or SIGTERM) asks the walk to stop at its next
    sample; a second one interrupts at once."""

    def __init__(self):
        self.requested = False

    def __enter__(self) -> _StopOnInterrupt:
        self._previous = [signal.signal(stop, self._handle) for stop in STOP_SIGNALS]
        return self

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc) -> None:
        for stop, previous in zip(STOP_SIGNALS, self._previous, strict=True):
            signal.signal(stop, previous)

    def __call__(self) -> bool:
        return self.requested


def _info(args: argparse.Namespace) -> int:
    import harpy
    from harpy.params import describe_parameters

    params = _load_params(args.params)
    print(harpy.load(params=params))
    print()
    print(describe_parameters(params))
    return 0


def _urdf(args: argparse.Namespace) -> int:
    from harpy.dynamics.urdf import urdf_text
    from harpy.sim.outputs import OutputFile

    out = OutputFile(args.out) if args.out is not None else None
    try:
        text = urdf_text(_load_params(args.params))
        if out is None:
            sys.stdout.write(text)
            return 0
        out.path.write_text(text)
        print(f"wrote {out.commit()}")
        return 0
    finally:
        if out is not None:
            out.discard()


def _gait_design(args: argparse.Namespace) -> int:
    import time

    from harpy.control.gait import load_gait
    from harpy.control.gait_design import design_gait, ensemble_members
    from harpy.sim.gait_check import check_gait

    robot, targets = _design_setup(args)
    initial = load_gait(args.initial, robot.params) if args.initial is not None else None

    def design():
        members = ensemble_members(robot)
        start = "from a guess" if initial is None else f"from {args.initial}"
        print(f"designing a gait: step {targets.step_length} m at {targets.speed} m/s,"
              f" {_plants(members)}, {start} (CasADi + IPOPT) ...", flush=True)
        started = time.perf_counter()
        gait = design_gait(robot, targets, members=members, initial=initial)
        record = gait.design
        print(f"solved in {time.perf_counter() - started:.1f} s, {record['ipopt_iterations']}"
              f" IPOPT iterations; cost {record['cost']:.4g} (N m)^2 s, cost of transport"
              f" {record['cost_of_transport']:.3f}")
        return gait

    gait, path = _designed_into(args.out, design)
    print(f"wrote {path}; checking it by simulation ...", flush=True)
    try:
        check = check_gait(robot, gait)
    except KeyboardInterrupt:
        raise UserInterruptError(f"interrupted while checking; the gait is in {path}, unchecked"
                          f" (check it with `harpy gait check {path}`)") from None
    print(check.format())
    return 0 if check.passed else 1


def _designed_into(out_path: str, design):
    """``design()``'s gait or library, written to ``out_path`` whole or not at all (Ctrl-C
    while designing writes nothing), and the path written."""
    from harpy.sim.outputs import OutputFile

    out = OutputFile(out_path)
    try:
        made = design()
        made.save(out.path)
        return made, out.commit()
    except KeyboardInterrupt:
        raise UserInterruptError(f"interrupted while designing; {out_path} was not"
                                 " written") from None
    finally:
        out.discard()


def _design_setup(args: argparse.Namespace):
    """The robot and the gait targets of ``harpy gait design`` and ``harpy gait library``."""
    import harpy
    from harpy.control.gait_design import GaitTargets

    robot = harpy.load(params=_load_params(args.params))
    given = {"step_length": args.step_length, "speed": args.speed}
    targets = GaitTargets(**{name: value for name, value in given.items() if value is not None})
    targets.validate(robot.params.double_support.duration)
    return robot, targets


def _plants(members) -> str:
    names = ", ".join(member.name for member in members)
    return f"{len(members)} plant{'s' if len(members) > 1 else ''} ({names})"


def _gait_library(args: argparse.Namespace) -> int:
    import time
    from dataclasses import replace

    from harpy.control.gait_design import ensemble_members
    from harpy.control.gait_library import design_library
    from harpy.sim.gait_check import check_gait

    robot, targets = _design_setup(args)
    try:
        speeds = tuple(float(text) for text in args.speeds.split(","))
    except ValueError:
        raise InputError(f"--speeds {args.speeds!r}: give speeds in m/s separated by commas,"
                         " e.g. 0.55,0.575,0.60") from None
    speeds = tuple(sorted(set(speeds) | {targets.speed}))
    for speed in speeds:
        replace(targets, speed=speed).validate(robot.params.double_support.duration)
    members = ensemble_members(robot)
    started = time.perf_counter()

    def progress(speed, gait) -> None:
        print(f"  {speed:.3f} m/s: solved in {gait.design['wall_time_s']:.1f} s,"
              f" {gait.design['ipopt_iterations']} IPOPT iterations", flush=True)

    def design():
        print(f"designing a library of {len(speeds)} gaits (step {targets.step_length} m;"
              f" {', '.join(f'{v:g}' for v in speeds)} m/s), {_plants(members)} ...",
              flush=True)
        return design_library(robot, targets, speeds, members, progress)

    library, path = _designed_into(args.out, design)
    print(f"wrote {path} in {time.perf_counter() - started:.1f} s; checking each gait by"
          " simulation ...", flush=True)
    passed = True
    for gait in library.gaits:
        check = check_gait(robot, gait, stability=True)
        passed &= check.passed
        radius = (f", spectral radius {check.poincare.spectral_radius:.3f}"
                  if check.poincare is not None else "")
        print(f"  {gait.speed:.3f} m/s: {'PASS' if check.passed else 'FAIL'}{radius}")
    return 0 if passed else 1


def _gait_check(args: argparse.Namespace) -> int:
    import harpy
    from harpy.control.gait import load_gait
    from harpy.sim.gait_check import check_gait
    from harpy.sim.walk import check_step_count

    check_step_count(args.steps, "--steps")
    params = _load_params(args.params)
    gait = load_gait(args.file, params)
    print(f"checking {args.file or 'the packaged default gait'} by simulation ...", flush=True)
    check = check_gait(harpy.load(params=params), gait, steps=args.steps)
    print(check.format())
    return 0 if check.passed else 1


class _ProgressBar:
    """A one-line progress bar on standard error, drawn only on a terminal (a log file gets
    no carriage returns)."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled and sys.stderr.isatty()

    def __call__(self, done: int, total: int) -> None:
        if self.enabled:
            filled = int(30 * done / total)
            sys.stderr.write(f"\rwalking [{'#' * filled}{'.' * (30 - filled)}] {done}/{total}"
                             " steps")
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


TABLE_LEGEND = (
    "post-imp, inv. err: distance to x_s0 after the impact and at the end of DS, in MPC"
    " tracking scales (hip x, z, torso pitch and rates, each over its mpc.scale_*); max mu:"
    " largest |tangential / normal| force; min N: smallest normal force (N); SS |u|, DS |u|:"
    " largest joint torque applied (N m) in SS, where a larger request is clipped at the"
    " limit (saturated_samples in summary.json), and in DS, where the MPC plans within the"
    " limit; MPC ms: median time of a DS MPC step; fallb: DS samples"
    " solved by the fallback QP; ERG: fraction of SS samples it governed")


def _walk_table(summary: dict) -> str:
    header = (f"{'step':>4} {'stance':>6} {'T (s)':>7} {'L (m)':>7} {'v (m/s)':>8}"
              f" {'post-imp':>9} {'inv. err':>9} {'max mu':>7} {'min N':>7} {'SS |u|':>7}"
              f" {'DS |u|':>7} {'thrust N':>9} {'MPC ms':>7} {'fallb':>5} {'ERG':>5}")

    def number(value, digits):
        return f"{value:.{digits}f}" if value is not None else "-"

    def milliseconds(value):
        return f"{value / 1e3:.3g}" if value is not None else "-"

    lines = [header]
    for step in summary["steps"]:
        lines.append(
            f"{step['index']:>4} {step['stance']:>6} {number(step['duration_s'], 3):>7}"
            f" {number(step['step_length_m'], 3):>7} {number(step['speed_mps'], 3):>8}"
            f" {number(step['post_impact_error'], 2):>9} {number(step['invariance_error'], 3):>9}"
            f" {number(step['max_friction_ratio']['overall'], 3):>7}"
            f" {number(step['min_normal_force_n']['overall'], 2):>7}"
            f" {number(step['peak_ss_torque_nm'], 3):>7}"
            f" {number(step['peak_ds_torque_nm'], 3):>7} {number(step['peak_thrust_n'], 2):>9}"
            f" {milliseconds(step['mpc_step_us_median']):>7} {step['mpc_fallbacks']:>5}"
            f" {number(step['erg_active_fraction'], 2):>5}")
    lines.append(TABLE_LEGEND)
    return "\n".join(lines)


VIDEO = "walk.gif"

# The walk options a campaign sample fixes (``harpy walk --campaign``), by their flags.
_SAMPLE_FIXES = {"steps": "--steps", "gait": "--gait", "params": "--params", "push": "--push",
                 "seed": "--seed", "initial_noise": "--initial-noise", "no_erg": "--no-erg",
                 "no_thrust": "--no-thrust", "ss_thrust": "--ss-thrust",
                 "no_step_to_step": "--no-step-to-step", "plant": "--plant"}


class _WalkSetup(NamedTuple):
    robot: Robot
    gait: Gait | GaitLibrary
    options: WalkOptions
    plant_robot: Robot | None  # the true body and floor, if not ``robot``
    gait_source: str
    replayed: tuple[str, CampaignRow | None] | None  # (campaign folder, its row) of a replay
    out: str                   # the output folder


WALK_OUT = "harpy-output"


def _replay_folder(campaign: str, sample: int, variant: str) -> str:
    """A campaign replay's own folder beside the campaign's: DIR-sample-K-VARIANT."""
    from pathlib import Path

    folder = Path(campaign).resolve()
    slug = "-".join("".join(c if c.isalnum() else " " for c in variant.lower()).split())
    return str(folder.with_name(f"{folder.name}-sample-{sample}-{slug}"))


def _walk_setup(args: argparse.Namespace) -> _WalkSetup:
    import harpy
    from harpy.control.gait_library import load_walking_gait, nominal_gait
    from harpy.sim.walk import WalkOptions

    if args.campaign is None:
        if args.sample is not None or args.variant is not None:
            raise InputError("--sample and --variant replay a campaign sample; give its"
                             " folder with --campaign DIR")
        # Options not given keep WalkOptions' defaults (None: a replay may not set them).
        given = {name: getattr(args, name) for name in ("steps", "seed", "initial_noise",
                                                        "plant")
                 if getattr(args, name) is not None}
        params = _load_params(args.params)
        robot = harpy.load(params=params)
        gait = load_walking_gait(args.gait, params)
        options = WalkOptions(mpc=args.mpc, erg=not args.no_erg, thrust=not args.no_thrust,
                              push=parse_push(args.push) if args.push is not None else None,
                              ss_thrust=args.ss_thrust,
                              step_to_step=not args.no_step_to_step, **given)
        options.validate(nominal_gait(gait))
        return _WalkSetup(robot, gait, options, None,
                          args.gait or "the packaged default gait", None,
                          WALK_OUT if args.out is None else args.out)
    from harpy.campaign.campaign import replay_setup
    from harpy.campaign.sample import nominal_robot, variant_gait

    fixed = [flag for name, flag in _SAMPLE_FIXES.items() if getattr(args, name) not in
             (None, False)] + (["--mpc"] if args.mpc != "qp" else [])
    if fixed:
        raise InputError(f"--campaign replays a sample as the campaign walked it; drop"
                         f" {', '.join(fixed)}")
    if args.sample is None:
        raise InputError("--campaign DIR needs --sample K, the sample to replay")
    setup, variant, row = replay_setup(args.campaign, args.sample, args.variant)
    robot, gait = nominal_robot(), variant_gait(variant.gait)
    options = setup.options(variant)
    return _WalkSetup(robot, gait, options, setup.plant_robot(robot.params),
                      f"{variant.gait}, campaign {args.campaign} sample {args.sample}"
                      f" ({variant.name})", (args.campaign, row),
                      _replay_folder(args.campaign, args.sample, variant.name)
                      if args.out is None else args.out)


def _walk(args: argparse.Namespace) -> int:
    from harpy.dynamics.kernel import compiles_held
    from harpy.sim.drawing import FigureProcess
    from harpy.sim.outputs import OutputFolder
    from harpy.sim.scene import VIDEO_RATE, build_scene
    from harpy.sim.walk import contact_verdict, run_walk

    robot, gait, options, plant_robot, gait_source, replayed, out_arg = _walk_setup(args)
    progress = _ProgressBar(options.steps, not args.quiet)
    # The figures' processes start while the walk runs (importing matplotlib meanwhile).
    # Kernels not yet compiled compile once the walk is written: the next run uses them,
    # and this one's walk and drawing keep the cores.
    with compiles_held(), OutputFolder(out_arg, "walk") as folder, FigureProcess() as figures:
        try:
            with _StopOnInterrupt() as stop:
                result = run_walk(robot, gait, options, progress=progress,
                                  gait_source=gait_source, stop=stop,
                                  plant_robot=plant_robot)
        except KeyboardInterrupt:
            raise UserInterruptError(f"interrupted; {out_arg} was not written") from None
        finally:
            progress.close()
        summary, trajectory = result.summary, result.trajectory
        if len(trajectory["t"]) == 0:
            raise UserInterruptError(f"interrupted before the first sample; {out_arg} was not"
                              " written")
        try:
            # The drawing first, the longest; the data and the replay beside it (meshcat is
            # slow to import).
            limits = (plant_robot or robot).params.limits
            video = None if args.no_video else (
                build_scene(robot, trajectory, summary, VIDEO_RATE), folder.path / VIDEO)
            drawn = figures.write(trajectory, summary, limits, folder.path, video)
            result.save(folder.path)
            from harpy.sim.replay import write_replay

            write_replay(robot, trajectory, summary, folder.path / "replay.html")
            drawn.result()
        except KeyboardInterrupt:
            raise UserInterruptError(f"interrupted while writing; the files written so far are in"
                              f" {folder.incomplete_path}/ (marked INCOMPLETE), and"
                              f" {out_arg} is as it was") from None
        out = folder.commit()
    if not args.quiet:
        print(_walk_table(summary))
    verdict = (f"FELL at step {summary['fall_step']}: {summary['fall_reason']}"
               if summary["fell"] else "no fall")
    verdict += f"; {contact_verdict(summary)}"
    print(f"{summary['steps_completed']}/{options.steps} steps, {verdict};"
          f" {summary['simulated_time_s']:.2f} s simulated in {summary['wall_time_s']:.2f} s"
          f" (real-time factor {summary['real_time_factor']:.2f}); wrote {out}/")
    if replayed is not None and not summary["interrupted"]:
        from harpy.campaign.campaign import compare_with_row

        print(compare_with_row(summary, options.steps, *replayed))
    if summary["interrupted"]:
        raise UserInterruptError(f"interrupted at {summary['simulated_time_s']:.2f} s, after"
                          f" {summary['steps_completed']} of {options.steps} steps; wrote what"
                          f" was simulated to {out}/ (\"interrupted\": true in summary.json)")
    return 0


def _campaign_spec(args: argparse.Namespace):
    from pathlib import Path

    from harpy.campaign.campaign import folder_spec
    from harpy.campaign.spec import load_spec

    # Resuming with no --spec takes the folder's; a folder without one is refused when the
    # campaign checks its folder.
    spec = (folder_spec(Path(args.out)) if args.spec is None and args.resume
            and Path(args.out).is_dir() else None) or load_spec(args.spec)
    return spec.with_overrides(samples=args.samples, seed=args.seed)


def _campaign(args: argparse.Namespace) -> int:
    from harpy.campaign.campaign import cost_line, headline, run_campaign

    spec = _campaign_spec(args)
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers {args.workers}: give 1 or more worker processes")
    if args.workers is not None and args.scheduler not in (None, "local"):
        raise InputError("--workers sizes a local pool or --scheduler local; a remote"
                         " scheduler has the workers it has: drop --workers")
    workers = args.workers or os.cpu_count() or 1
    names = ", ".join(v.name for v in spec.variants)

    def progress(done: int, total: int):
        from tqdm import tqdm

        # Called once the folder is checked: a refused one prints only its error.
        resumed = f", {done} done before" if done else ""
        print(f"campaign: {total} samples x {len(spec.variants)} variants ({names}),"
              f" {spec.steps} steps each, seed {spec.seed}{resumed}", flush=True)

        # disable=None: drawn on a terminal only (a log file gets no carriage returns)
        bars.append(tqdm(total=total, initial=done, unit="sample",
                         disable=True if args.quiet else None, dynamic_ncols=True,
                         smoothing=0.05))
        return bars[-1].update

    bars = []
    try:
        with _StopOnInterrupt() as stop:
            result = run_campaign(spec, args.out, workers=workers, scheduler=args.scheduler,
                                  resume=args.resume, progress=progress, stop=stop)
    finally:
        for bar in bars:
            bar.close()
    summary = result.summary
    print(headline(summary))
    if summary["run"] is not None:
        print(cost_line(summary["run"]))
    print(f"{summary['samples_done']}/{spec.samples} samples done; wrote {result.folder}/"
          " (results.parquet, summary.json, "
          f"{', '.join(p.name for p in result.figures) or 'no figures yet'})")
    resume = f"`harpy campaign --out {args.out} --resume` completes it"
    if result.failure is not None:
        print(f"harpy campaign: stopped: {result.failure}; {resume}", file=sys.stderr)
        return 1
    if summary["samples_with_errors"]:
        print(f"harpy campaign: a walk raised in {len(summary['samples_with_errors'])}"
              f" sample(s) (a bug; see fall_reason in results.parquet); {resume} once"
              " fixed", file=sys.stderr)
        return 1
    if result.stopped:
        raise UserInterruptError(f"interrupted after {summary['samples_done']} of"
                                 f" {spec.samples} samples, kept in {result.folder}/;"
                                 f" {resume}")
    return 0


def _erg_compare(args: argparse.Namespace) -> int:
    import harpy
    from harpy.control.gait import load_gait
    from harpy.sim.erg_comparison import compare_standard_and_erg
    from harpy.sim.figures import write_erg_comparison_figures
    from harpy.sim.hybrid import FallError
    from harpy.sim.outputs import OutputFolder

    params = _load_params(args.params)
    robot, gait = harpy.load(params=params), load_gait(args.gait, params)
    hip_velocity = (args.hip_velocity_x, args.hip_velocity_z)
    with OutputFolder(args.out, "erg-compare") as folder:
        print(f"post-impact hip velocity + {hip_velocity} m/s, torso rate + {args.torso_rate}"
              " rad/s: DS, then one step with each SS controller ...", flush=True)
        try:
            comparison = compare_standard_and_erg(robot, gait, hip_velocity, args.torso_rate)
        except FallError as fall:
            raise InputError(f"the perturbed post-impact state falls in double support"
                             f" ({fall}); give a smaller --hip-velocity-x/z or --torso-rate"
                             ) from None
        print(comparison.table())
        comparison.save(folder.path)
        paths = write_erg_comparison_figures(comparison, folder.path)
        out = folder.commit()
    print(f"wrote {out}/ ({', '.join(p.name for p in paths)} and the data)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    import harpy
    from harpy.control.gait import DEFAULT_GAIT, packaged_gaits

    parser = _Parser(prog="harpy", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"harpy {harpy.__version__}")
    commands = parser.add_subparsers(dest="command", required=True)

    walk = commands.add_parser(
        "walk", help="the full thruster-assisted walk on a gait (default: the packaged gait)")
    walk.add_argument("--steps", type=int, help="steps to walk (default 5)")
    walk.add_argument("--out", help=f"output folder (default {WALK_OUT}; a campaign replay's:"
                      " DIR-sample-K-VARIANT beside the campaign folder DIR)")
    walk.add_argument("--mpc", choices=("qp", "nmpc"), default="qp",
                      help="DS controller: linearised MPC on ProxSuite (qp) or CasADi NMPC")
    walk.add_argument("--plant", help="what stands for the robot: rigid, the contact-faithful"
                      " plant (default), or mujoco (pip install 'harpy[mujoco]')")
    walk.add_argument("--no-erg", action="store_true", help="standard SS control (no ERG)")
    walk.add_argument("--no-thrust", action="store_true", help="thrust forced to zero in DS")
    walk.add_argument("--ss-thrust", action="store_true",
                      help="thrust in SS for push recovery (beyond the paper)")
    walk.add_argument("--no-step-to-step", action="store_true",
                      help="walk a gait library's nominal gait only")
    walk.add_argument("--push", help="push on the torso during SS, e.g. 'impulse=0.15,step=2,"
                      "phase=0.3' (N s) or 'force=2,duration=0.1,at=1.0,angle=0' (N, s, deg)")
    walk.add_argument("--seed", type=int,
                      help="seed of the initial-state perturbation (see --initial-noise)")
    walk.add_argument("--initial-noise", type=_finite,
                      help="random perturbation of x_s0's rates, in MPC tracking scales"
                      " (default 0: start on the orbit)")
    walk.add_argument("--gait", help="gait or gait library JSON, or a packaged one by name:"
                      f" {', '.join(packaged_gaits())} (default: {DEFAULT_GAIT})")
    walk.add_argument("--params", help="TOML file of parameter overrides")
    walk.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    walk.add_argument("--no-video", action="store_true",
                      help=f"do not write {VIDEO} (the side view for papers and slides)")
    walk.add_argument("--campaign", metavar="DIR", help="replay a sample of the campaign in"
                      " DIR, with the same numbers (with --sample, and --variant)")
    walk.add_argument("--sample", type=int, metavar="K", help="the campaign sample to replay")
    walk.add_argument("--variant", help="the campaign variant to replay (default: its first)")
    walk.set_defaults(run=_walk)

    campaign = commands.add_parser(
        "campaign", help="robustness campaign: seeded pushes, floors and model errors, walked"
        " by every controller variant (default: the packaged campaign)")
    campaign.add_argument("--spec", help="campaign TOML (default: the packaged"
                          " default_campaign.toml)")
    campaign.add_argument("--samples", type=int, help="samples (default: the spec's)")
    campaign.add_argument("--seed", type=int, help="seed of the samples (default: the spec's)")
    campaign.add_argument("--out", default="harpy-campaign",
                          help="output folder (default harpy-campaign)")
    campaign.add_argument("--workers", type=int, help="local worker processes (default: all"
                          " cores), or the size of --scheduler local")
    campaign.add_argument("--scheduler", metavar="ADDRESS", help="run on Dask distributed:"
                          " tcp://HOST:8786, or local for a LocalCluster (the cluster extra)")
    campaign.add_argument("--resume", action="store_true",
                          help="complete the campaign in --out, without redoing what is done")
    campaign.add_argument("--quiet", action="store_true", help="no progress bar")
    campaign.set_defaults(run=_campaign)

    info = commands.add_parser("info", help="print the model summary and every parameter")
    info.add_argument("--params", help="TOML file of parameter overrides")
    info.set_defaults(run=_info)

    urdf = commands.add_parser("urdf", help="write the URDF for a parameter set")
    urdf.add_argument("--params", help="TOML file of parameter overrides")
    urdf.add_argument("--out", help="output path (default: standard output)")
    urdf.set_defaults(run=_urdf)

    erg = commands.add_parser(
        "erg-compare", help="standard SS control against the ERG from one perturbed"
        " post-impact state (set the limits with --params)")
    erg.add_argument("--hip-velocity-x", type=_finite, default=0.0,
                     help="m/s added to the post-impact hip velocity (default 0)")
    erg.add_argument("--hip-velocity-z", type=_finite, default=-0.15,
                     help="m/s added, negative lands harder (default -0.15)")
    erg.add_argument("--torso-rate", type=_finite, default=0.0, help="rad/s added (default 0)")
    erg.add_argument("--out", default="harpy-erg", help="output folder (default harpy-erg)")
    erg.add_argument("--gait", help="gait JSON (default: the packaged gait)")
    erg.add_argument("--params", help="TOML file of parameter overrides, e.g. [erg]"
                     " vlip_force_max = 9.0")
    erg.set_defaults(run=_erg_compare)

    gait = commands.add_parser("gait", help="offline gait design and checking")
    gait_commands = gait.add_subparsers(dest="gait_command", required=True)
    design = gait_commands.add_parser("design", help="find a periodic gait (CasADi + IPOPT)")
    design.add_argument("--step-length", type=_finite,
                        help="m (default: the default targets, GaitTargets.step_length)")
    design.add_argument("--speed", type=_finite,
                        help="m/s (default: the default targets, GaitTargets.speed)")
    design.add_argument("--out", required=True, help="gait JSON file to write")
    design.add_argument("--params", help="TOML file of parameter overrides ([design]: the"
                        " margins and the ensemble)")
    design.add_argument("--initial", help="gait JSON or packaged gait name to start from"
                        " (default: a continuation from an inverse-kinematics guess)")
    design.set_defaults(run=_gait_design)
    library = gait_commands.add_parser(
        "library", help="gaits of one step length at several speeds, for step-to-step control")
    library.add_argument("--speeds", default="0.55,0.575,0.60",
                         help="m/s, separated by commas (default 0.55,0.575,0.60: with the"
                         " default reserves no gait exists below 0.55); the nominal --speed"
                         " is one of them")
    library.add_argument("--step-length", type=_finite,
                         help="m (default: the default targets, GaitTargets.step_length)")
    library.add_argument("--speed", type=_finite,
                         help="m/s, the nominal gait's (default: GaitTargets.speed)")
    library.add_argument("--out", required=True, help="gait library JSON file to write")
    library.add_argument("--params", help="TOML file of parameter overrides")
    library.set_defaults(run=_gait_library)
    check = gait_commands.add_parser(
        "check", help="simulate a gait: margins, Poincare eigenvalues, verdict (exit 1: FAIL)")
    check.add_argument("file", nargs="?", help="gait JSON (default: the packaged gait)")
    check.add_argument("--steps", type=int, default=3, help="steps to simulate (default 3)")
    check.add_argument("--params", help="TOML file of parameter overrides")
    check.set_defaults(run=_gait_check)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as done:  # --help, --version, or a usage error (one line, status 2)
        return done.code
    import warnings

    # Warnings (a gait made for other parameters) read as one line, like errors.
    plain = warnings.formatwarning
    warnings.formatwarning = lambda message, category, *_: (
        f"harpy {args.command}: warning: {message}\n")
    # SIGTERM interrupts as Ctrl-C does (KeyboardInterrupt), where no command answers it.
    terminate = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        from harpy.dynamics.kernel import check_settings

        check_settings()
        return args.run(args)
    except OutputError as error:  # the machine's fault, not the command's: status 1
        print(f"harpy {args.command}: error: {error}", file=sys.stderr)
        return 1
    except HarpyError as error:
        print(f"harpy {args.command}: error: {error}", file=sys.stderr)
        return 2
    except UserInterruptError as stopped:
        print(f"harpy {args.command}: {stopped}", file=sys.stderr)
        return INTERRUPTED
    except KeyboardInterrupt:
        print(f"harpy {args.command}: interrupted", file=sys.stderr)
        return INTERRUPTED
    except BrokenPipeError:
        # The reader has gone. Point stdout at /dev/null so that the interpreter's final
        # flush does not raise again (the recipe of Python's signal documentation).
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    finally:
        warnings.formatwarning = plain
        signal.signal(signal.SIGTERM, terminate)


def console() -> None:
    """The ``harpy`` command: ``main``, its status the process's. What the process holds is
    put out of the collector's reach first (``gc.freeze``): the interpreter's teardown then
    does not walk it again, for objects about to go with the process."""
    status = main()
    gc.freeze()
    sys.exit(status)


if __name__ == "__main__":
    console()
