"""`labrig run-sweep` and `labrig resume`: the main job, with a progress bar and a dry-run."""

from __future__ import annotations

import errno
import math
import socket
import tempfile
import threading
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar, cast

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from labrig.cli.common import (
    SESSION_HELP,
    SESSIONS_DIR_HELP,
    USER_ERRORS,
    VISA_LIBRARY_HELP,
    console,
    err_console,
    hz,
    open_session,
    plural,
    seconds,
    visa_library,
    volts,
    warn_doubts,
)
from labrig.errors import ConfigError
from labrig.terminal_text import shown
from labrig.units import format_hz
from labrig.validation import one_line

T = TypeVar("T")

if TYPE_CHECKING:  # the bench, model and session modules load when a command runs, so --help starts fast
    from collections.abc import Callable

    from labrig.analysis.adaptive import AdaptiveSettings
    from labrig.bench_file import BenchConfig
    from labrig.events import EventBus, Prompt, PromptAnswered, RunFinished
    from labrig.plan import SweepPlan
    from labrig.runner import Reposition
    from labrig.session.store import Session

REPOSITION = ("prompt", "auto", "never")
#: The CLI option behind each plan field, so a bad value is reported under the name the user typed.
PLAN_OPTIONS = {"start_hz": "--start", "stop_hz": "--stop", "step_hz": "--step", "volts": "--volts",
                "repeats": "--repeats", "order": "--order", "settle_s": "--settle", "record_s": "--record",
                "seed": "--seed", "adaptive": "--adaptive"}
ADAPTIVE_OPTIONS = {"budget": "--budget", "min_step_hz": "--min-step", "batch": "--batch"}


def run_sweep(
    robot: str = typer.Option(..., "--robot", help="robot profile: 60deg, 45deg or a TOML path"),
    bench: str = typer.Option("sim", "--bench", help="built-in bench (sim) or a bench TOML file"),
    start: str = typer.Option("10k", "--start", help="first frequency"),
    stop: str = typer.Option("100k", "--stop", help="last frequency"),
    step: str | None = typer.Option(None, "--step", help="frequency step [default: 1k; with --adaptive the coarse "
                                    "pass's, 4k]"),
    volts_text: str = typer.Option("75", "--volts", help="peak volts at the PZT"),
    repeats: int = typer.Option(3, "--repeats", help="repeats of the whole sweep (error bars)"),
    order: str = typer.Option("ascending", "--order", help="ascending, descending, shuffled or alternating"),
    settle: str = typer.Option("0.5s", "--settle", help="time with the drive on before recording"),
    record: str = typer.Option("1s", "--record", help="recording time per step"),
    seed: int | None = typer.Option(None, "--seed", help="seed of the shuffled order and, on a sim bench, of its "
                                    "scatter and camera noise (the session stores it as [sim] seed) [default: "
                                    "order 0, the bench file's [sim] seed]"),
    adaptive: bool = typer.Option(False, "--adaptive", help="a coarse pass, then steps added where the data call "
                                  "for them: peaks, reversals, unresolved features (docs/sweeps.md)"),
    budget: int = typer.Option(45, "--budget", help="--adaptive: most frequencies per repeat, coarse pass included"),
    min_step: str = typer.Option("0.1k", "--min-step", help="--adaptive: intervals this narrow are not split"),
    batch: int = typer.Option(4, "--batch", help="--adaptive: frequencies added per round"),
    realtime: bool = typer.Option(False, "--realtime",
                                  help="sim bench: run on the wall clock instead of a virtual one"),
    reposition: str = typer.Option("auto", "--reposition", help="prompt, auto (sim resets itself) or never"),
    dry_run: bool = typer.Option(False, "--dry-run", help="check and print the plan; switch nothing on"),
    sessions_dir: Path = typer.Option(Path("sessions"), "--sessions-dir", help="where session folders go"),
    overrides: list[str] = typer.Option([], "--set", help="override a robot profile field, e.g. kappa=20"),
    yes: bool = typer.Option(False, "--yes", help="real bench: skip the confirmation of the amplifier's gain knob"),
    library: Path | None = typer.Option(None, "--visa-library", help=VISA_LIBRARY_HELP),
    live: bool = typer.Option(False, "--live", help="serve a live page of the run (needs the live extra)"),
    port: int = typer.Option(8765, "--port", help="--live: TCP port of the page (0: any free port)"),
    host: str = typer.Option("127.0.0.1", "--host", help="--live: address to listen on (not loopback: warned)"),
) -> None:
    """Step the plan on the bench, film and track every step, and store speeds beside the model's predictions."""
    from labrig.bench_file import load_bench
    from labrig.drive_limits import check_pzt_volts
    from labrig.robot import load_robot
    from labrig.sweep import create_session, estimate, predictions_table, require_space, tracking_options

    mode = _reposition(reposition)
    profile = load_robot(robot, overrides)
    warn_doubts(profile.params)
    config = seeded_bench(load_bench(bench), seed)
    library_path = visa_library(library)
    adaptive_settings = _adaptive(budget, hz(min_step, "--min-step"), batch) if adaptive else None
    step_text = step or ("4k" if adaptive else "1k")
    plan = _plan(start=hz(start, "--start"), stop=hz(stop, "--stop"), step=hz(step_text, "--step"),
                 volts=volts(volts_text, "--volts"), repeats=repeats, order=order, settle=seconds(settle, "--settle"),
                 record=seconds(record, "--record"), seed=0 if seed is None else seed, adaptive=adaptive_settings)
    check_pzt_volts(config, plan.volts)
    _check_sessions_dir(sessions_dir)
    dry = estimate(config, plan, sessions_dir)
    _print_plan(plan, config.name, profile.name, dry)
    if dry_run:
        for run_number, line in _step_lines(plan):
            console.print(f"      run {run_number}: {line}")
        if plan.adaptive is not None:
            console.print(f"      then rounds of up to {plan.adaptive.batch} frequencies placed from the data, up to "
                          f"{plan.adaptive.budget} per repeat; limits checked for all "
                          f"{plan.possible_frequencies().size} frequencies it may place")
        console.print("[green]dry run: every limit checked for the whole plan; nothing was switched on[/]")
        return
    require_space(dry, sessions_dir)
    from labrig.cli.model_options import compile_notice

    # The predictions (on a fresh install: the model's one-off compile) run on a thread while the user confirms
    # the manual settings and the live page's port is reserved.
    with compile_notice():
        pending = _in_background(predictions_table, profile, plan)
        _confirm_manual_settings(config, plan.volts, yes, live)
        from labrig.live.link import reserve

        live_socket = reserve(live, host, port)
        with console.status("computing the model's predictions"):
            predictions = pending()
    session = create_session(sessions_dir, robot, profile, config, plan, tracking_options(config),
                             bench_source=bench_source(bench))
    session.write_predictions(predictions)
    console.print(f"session [bold]{session.path}[/]")
    _run(session, realtime=realtime, reposition=mode, visa_library=library_path, live=live_socket,
         ask_gain=live and not yes)


def _in_background(work: Callable[..., T], *args: object) -> Callable[[], T]:
    """Start `work(*args)` on a daemon thread; the returned function waits for its result (or re-raises its
    error). A daemon thread, so a declined prompt or Ctrl-C exits at once instead of waiting for the work."""
    done = threading.Event()
    results: list[T] = []
    errors: list[BaseException] = []

    def target() -> None:
        try:
            results.append(work(*args))
        except BaseException as exc:  # handed to the waiting caller, raised there
            errors.append(exc)
        finally:
            done.set()

    threading.Thread(target=target, name="labrig-background", daemon=True).start()

    def result() -> T:
        while not done.wait(0.1):  # a timed wait, so Ctrl-C reaches the main thread
            pass
        if errors:
            raise errors[0]
        return results[0]

    return result


def resume(
    session_ref: str = typer.Argument(..., metavar="SESSION", help=SESSION_HELP),
    realtime: bool = typer.Option(False, "--realtime", help="sim bench: run on the wall clock"),
    reposition: str = typer.Option("auto", "--reposition", help="prompt, auto or never"),
    yes: bool = typer.Option(False, "--yes", help="real bench: skip the confirmation of the amplifier's gain knob"),
    sessions_dir: Path = typer.Option(Path("sessions"), "--sessions-dir", help=SESSIONS_DIR_HELP),
    library: Path | None = typer.Option(None, "--visa-library", help=VISA_LIBRARY_HELP),
    live: bool = typer.Option(False, "--live", help="serve a live page of the run (needs the live extra)"),
    port: int = typer.Option(8765, "--port", help="--live: TCP port of the page (0: any free port)"),
    host: str = typer.Option("127.0.0.1", "--host", help="--live: address to listen on (not loopback: warned)"),
) -> None:
    """Complete an interrupted session: only the steps its journal lacks are run; nothing is redone or lost."""
    from labrig.sweep import resumable

    mode = _reposition(reposition)
    library_path = visa_library(library)
    session = resumable(open_session(session_ref, sessions_dir))
    with session.exclusive():  # refuse a session in use before any prompt or progress bar
        pass
    manifest = session.manifest
    done = len(session.steps())
    _require_space_left(session, manifest.plan.n_steps - done)
    at_most = "at most " if manifest.plan.adaptive is not None else ""
    console.print(f"resuming [bold]{session.path}[/]: {done} of {at_most}{plural(manifest.plan.n_steps, 'step')} "
                  "already recorded")
    _confirm_manual_settings(manifest.bench, manifest.plan.volts, yes, live)
    from labrig.live.link import reserve

    _run(session, realtime=realtime, reposition=mode, visa_library=library_path,
         live=reserve(live, host, port), ask_gain=live and not yes)


def seeded_bench(config: BenchConfig, seed: int | None) -> BenchConfig:
    """The bench with `--seed` as its sim robot's and camera's seed (sessions that differ only in their noise);
    unchanged without a seed or on a real bench (there it seeds only the shuffled order)."""
    if seed is None or config.sim is None:
        return config
    return config.model_copy(update={"sim": config.sim.model_copy(update={"seed": seed})})


def _require_space_left(session: Session, left: int) -> None:
    """Resume checks the disk like run-sweep, before the bench is opened (nothing switched on for a full disk)."""
    from labrig.estimate import estimate, for_steps, require_space

    if left > 0:
        manifest = session.manifest
        dry = estimate(manifest.bench, manifest.plan, session.path)
        require_space(for_steps(dry, left), session.path, f"the {plural(left, 'step')} left")


def _plan(*, start: float, stop: float, step: float, volts: float, repeats: int, order: str, settle: float,
          record: float, seed: int, adaptive: AdaptiveSettings | None = None) -> SweepPlan:
    from pydantic import ValidationError

    from labrig.plan import SweepPlan

    try:
        return SweepPlan(start_hz=start, stop_hz=stop, step_hz=step, volts=volts, repeats=repeats, order=order,
                         settle_s=settle, record_s=record, seed=seed, adaptive=adaptive)
    except ValidationError as exc:
        raise ConfigError(one_line(exc, PLAN_OPTIONS), "check the values given to run-sweep") from None


def _adaptive(budget: int, min_step_hz: float, batch: int) -> AdaptiveSettings:
    from pydantic import ValidationError

    from labrig.analysis.adaptive import AdaptiveSettings

    try:
        return AdaptiveSettings(budget=budget, min_step_hz=min_step_hz, batch=batch)
    except ValidationError as exc:
        raise ConfigError(one_line(exc, ADAPTIVE_OPTIONS), "check the --adaptive options") from None


def _check_sessions_dir(sessions_dir: Path) -> None:
    """A sessions folder that cannot be created or written is named as such (not as a lack of free space)."""
    probe = sessions_dir
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        with tempfile.TemporaryFile(dir=probe):  # os.access says yes to root even on /proc
            pass
    except OSError:
        raise ConfigError(f"--sessions-dir {sessions_dir}: {probe} is not a writable folder",
                          "pass a folder you can write to, e.g. --sessions-dir ~/sessions") from None


def _confirm_manual_settings(bench: BenchConfig, volts: float, yes: bool, live: bool = False) -> None:
    """The amplifier cannot be read remotely: the operator confirms its gain knob before anything is switched on.
    With `--live` the question is asked later, on the run's bus (`_ask_gain`), so the page can answer it too."""
    if bench.is_simulated or yes or live:
        return
    console.print(f"[bold yellow]check the amplifier by hand[/]: {_gain_text(bench, volts, knob='[bold]{}[/]')}")
    if not typer.confirm("Is the gain set as stated?", default=False):
        raise ConfigError("the amplifier's gain was not confirmed",
                          "set the knob to the bench file's gain_v_per_v (or edit the file), then run again")


def _gain_text(bench: BenchConfig, volts: float, knob: str = "{}") -> str:
    """The gain-knob check in one sentence: what the knob must be at (formatted by `knob`, e.g. in bold) and
    what the PZT then gets."""
    gain = bench.amplifier.gain_v_per_v
    return (f"it is ON, its gain knob is at {knob.format(f'{gain:g} V/V')} (so {volts:g} V at the PZT needs "
            f"{2 * volts / gain:.4g} Vpp from the generator), and the PZT is connected.")


def _gain_details(bench: BenchConfig, volts: float) -> dict[str, str]:
    """The gain question's facts for the live page: the knob, the resulting drive and the limit."""
    gain = bench.amplifier.gain_v_per_v
    limit = bench.safety.max_pzt_volts
    return {"amplifier gain knob": f"{gain:g} V/V",
            "PZT drive": f"{volts:g} V peak (generator {2 * volts / gain:.4g} Vpp)",
            "limit": f"{limit:g} V peak at the PZT (safety.max_pzt_volts; generator capped at "
                     f"{2 * limit / gain:.4g} Vpp)"}


#: The gain question's answers on the live page (answer → button label); the terminal answers y or n.
GAIN_CHOICES = {"yes": "Yes: the gain is set as stated, start", "no": "No: end the run (nothing switched on)"}


def _ask_gain(session: Session, volts: float) -> Callable[[EventBus, BenchConfig], None]:
    """The gain-knob question for `run_session(confirm=...)`: asked on the bus once the bench is open with its
    output off, answered at the terminal or on the live page (first answer wins); no ends the run."""

    def confirm(bus: EventBus, bench: BenchConfig) -> None:
        from labrig.events import Declined, OutputOff

        if bench.is_simulated:
            return
        bus.publish(OutputOff(confirmed=True))  # the bench opened: Rig.open read OFF back, so the page says off
        reply = bus.ask(f"Check the amplifier by hand: {_gain_text(bench, volts)} Is the gain set as stated? (y/N) ",
                        choices=GAIN_CHOICES, details=_gain_details(bench, volts))
        if (reply.text or "").strip().lower() not in ("y", "yes"):
            raise Declined(f"the amplifier's gain was not confirmed (answered on the {reply.source})",
                           f"set the knob to {bench.amplifier.gain_v_per_v:g} V/V, then: labrig resume {session.path}")

    return confirm


def _step_lines(plan: SweepPlan) -> list[tuple[int, str]]:
    """Each repeat's frequency order in one line: a range when it is monotonic, else every frequency."""
    lines = []
    for run_number in range(1, plan.repeats + 1):
        freqs = [s.freq_hz for s in plan.steps() if s.run == run_number]
        if len(freqs) > 2 and (freqs == sorted(freqs) or freqs == sorted(freqs, reverse=True)):
            lines.append((run_number, f"{format_hz(freqs[0])} → {format_hz(freqs[-1])} ({plural(len(freqs), 'step')})"))
        else:
            lines.append((run_number, ", ".join(f"{f / 1e3:g}" for f in freqs) + " kHz"))
    return lines


def _print_plan(plan: SweepPlan, bench_name: str, robot_name: str, dry) -> None:
    grid = (f"adaptive: a coarse pass in {format_hz(plan.step_hz)} steps ({plan.n_grid} frequencies), then up to "
            f"{plan.n_frequencies} frequencies down to {format_hz(plan.adaptive.min_step_hz)} apart"
            if plan.adaptive is not None else
            f"{format_hz(plan.step_hz)} steps ({plan.n_frequencies} frequencies)")
    console.print(
        f"plan: {robot_name} on bench {bench_name}: {format_hz(plan.start_hz)} → {format_hz(plan.stop_hz)} in "
        f"{grid} × {plural(plan.repeats, 'repeat')}, "
        f"{plan.order}, {plan.volts:g} V at the PZT (generator {dry.check.generator_vpp:.4g} Vpp, ceiling "
        f"{dry.check.vpp_ceiling:.4g} Vpp), settle {plan.settle_s:g} s + record {plan.record_s:g} s per step")
    console.print(
        f"      {'at most ' if plan.adaptive is not None else ''}{plural(dry.n_steps, 'step')}, about "
        f"{dry.duration_s / 60:.1f} min on a real bench, about "
        f"{dry.disk_bytes / 2**20:.0f} MiB of video ({dry.free_bytes / 2**30:.1f} GiB free), peak PZT current "
        f"{dry.check.max_current_a * 1e3:.0f} mA")


def _reposition(value: str) -> Reposition:
    """The --reposition mode, checked."""
    if value not in REPOSITION:
        raise ConfigError(f"--reposition {value!r} is not known", f"use one of {', '.join(REPOSITION)}")
    return cast("Reposition", value)


def _run(session: Session, *, realtime: bool, reposition: Reposition, visa_library: str | None = None,
         live: socket.socket | None = None, ask_gain: bool = False) -> None:
    """Run with a progress bar subscribed to the event stream; the last line says what is known of the output.
    Signals stay handled until that line is printed (late ones are absorbed, never a traceback). `ask_gain`:
    the gain-knob question is asked on the bus once the live page is up (real benches only)."""
    from labrig.events import EventBus
    from labrig.live.link import serve_run
    from labrig.runner import RunnerHooks
    from labrig.safety.signals import shielded, termination_guard
    from labrig.session_run import run_session

    bus = EventBus(session.path.name)
    progress = _progress_display(session, bus, live is not None)
    with termination_guard():
        outcome: BaseException | None = None
        try:
            with progress, serve_run(session, bus, live, _say):
                run_session(session, realtime=realtime, reposition=reposition, bus=bus,
                            hooks=RunnerHooks(prompt=None), visa_library=visa_library,
                            confirm=_ask_gain(session, session.manifest.plan.volts) if ask_gain else None)
        except BaseException as exc:  # noqa: BLE001 - reported below, with the safe state last
            outcome = exc
        with shielded():
            _report(session, bus, outcome)


def _report(session: Session, bus: EventBus, outcome: BaseException | None) -> None:
    """The closing lines of a run (and its exit code), the safe-state line always last."""
    from labrig.safety.signals import Terminated, describe

    if outcome is None:
        speeds = session.speeds()
        _say(f"[green]complete[/]: {plural(len(session.steps()), 'step')} recorded, {len(speeds)} analysed → "
             f"{session.path / 'speeds.csv'}")
        _say_safe_state(bus.finished)
        return
    if isinstance(outcome, (KeyboardInterrupt, Terminated)):
        how = bus.cancel.reason if bus.cancel.cancelled else describe(outcome)
        _say(f"[yellow]interrupted ({how})[/]: finish with: labrig resume {session.path}")
        code = 130
    elif isinstance(outcome, USER_ERRORS):
        _say(f"[bold red]error:[/] {shown(str(outcome))}", err=True)
        code = 2
    elif isinstance(outcome, OSError) and outcome.errno == errno.ENOSPC:
        _say(f"[bold red]error:[/] the disk is full ({shown(str(outcome.filename or outcome))}) — free some "
             f"space, then run labrig resume {session.path} (recorded steps are kept)", err=True)
        code = 2
    else:
        _say_safe_state(bus.finished)
        raise outcome
    _say_safe_state(bus.finished)
    raise typer.Exit(code) from None


def _progress_display(session: Session, bus: EventBus, live: bool = False) -> Progress:
    """A rich progress bar fed by the event stream (on the bus thread); prompts are answered at the terminal
    (and, with `live`, on the live page as well)."""
    manifest = session.manifest
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[freq]}"), TextColumn("last {task.fields[speed]}"),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    progress = Progress(*columns, console=console, transient=False)
    task = progress.add_task("sweep", total=manifest.plan.n_steps, completed=len(session.steps()), freq="",
                             speed="–")

    from labrig.events import AnalysisDone, Prompt, PromptAnswered, StepJournaled

    prompts = TerminalPrompts(progress, live)

    def on_event(event) -> None:
        if isinstance(event, StepJournaled):
            progress.update(task, completed=event.done, freq=f"{format_hz(event.freq_hz)} run {event.run}")
        elif isinstance(event, AnalysisDone) and event.speed_mm_s is not None and math.isfinite(event.speed_mm_s):
            progress.update(task, speed=f"{event.speed_mm_s:+.2f} mm/s ({format_hz(event.freq_hz or 0)})")
        elif isinstance(event, Prompt):
            prompts.ask(event)
        elif isinstance(event, PromptAnswered):
            prompts.answered(event)

    bus.subscribe(on_event)
    return progress


class TerminalPrompts:
    """Answers the run's prompts at the terminal while the live page may answer them too (first answer wins).

    One line read answers the prompt open when it is typed: a read still waiting after the page answered
    serves the next prompt instead of starting a second reader that would compete for the same line. The
    end of input (no terminal) leaves the prompts to the page. Called on the bus thread.
    """

    def __init__(self, progress: Progress, live: bool) -> None:
        self.progress = progress
        self.elsewhere = "answer it on the live view" if live else "the run waits; Ctrl-C ends it (resumable)"
        self._lock = threading.Lock()
        self._open: Prompt | None = None
        self._reading = False
        self._eof = False

    def ask(self, prompt: Prompt) -> None:
        with self._lock:
            self._open = prompt
            start = not (self._reading or self._eof)
            self._reading = self._reading or start
            eof = self._eof
        self.progress.stop()
        if start:
            threading.Thread(target=self._read, args=(prompt.message,), daemon=True,
                             name="labrig-prompt-terminal").start()
        else:  # a read is already waiting for a line (or there is no input): show the new question
            _say(escape(prompt.message) + (f" (no terminal input: {self.elsewhere})" if eof else ""))

    def answered(self, event: PromptAnswered) -> None:
        with self._lock:
            if self._open is not None and self._open.prompt_id == event.prompt_id:
                self._open = None
        if event.source != "terminal":
            _say(f"answered on the {event.source}")
        self.progress.start()

    def _read(self, message: str) -> None:
        try:
            line: str | None = console.input(escape(message))
        except EOFError:
            line = None
        with self._lock:
            self._reading, self._eof = False, line is None
            prompt = self._open
        if line is None:
            _say(f"no terminal input: {self.elsewhere}")
        elif prompt is not None:
            prompt.reply.answer(line, "terminal")


def _say(text: str, err: bool = False) -> None:
    """A console line that survives a closed terminal (SIGHUP): the session status holds the same words."""
    try:
        (err_console if err else console).print(text, highlight=False, soft_wrap=True)
    except OSError:
        pass


def _say_safe_state(finished: RunFinished | None) -> None:
    """The final line: exactly what is known of the generator's output."""
    from labrig.rig import FRONT_PANEL

    if finished is None:  # refused before the bench was opened
        _say("nothing was switched on (the bench was not opened)")
        return
    state = finished.safe_state
    if state == "off_confirmed":
        _say("[green]generator output OFF confirmed[/]")
    elif state == "never_switched_on":
        _say("generator output never switched on by this run")
    else:
        _say(f"[bold red]{FRONT_PANEL}[/]", err=True)


def bench_source(bench: str) -> str:
    """What the session records as its bench's origin: a built-in name, or the file's absolute path."""
    from labrig.bench_file import BUILTIN_BENCHES

    return bench if bench in BUILTIN_BENCHES else str(Path(bench).resolve())


def register(app: typer.Typer) -> None:
    app.command("run-sweep")(run_sweep)
    app.command("resume")(resume)
