"""`labrig bench check` and `labrig safe`: connect, identify, show limits, and leave every output off."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.markup import escape
from rich.table import Table

from labrig.cli.common import USER_ERRORS, VISA_LIBRARY_HELP, console, err_console, visa_library, volts

if TYPE_CHECKING:
    from labrig.bench_file import BenchConfig
    from labrig.rig import Rig

bench_app = typer.Typer(help="Check a bench's instruments and limits.", no_args_is_help=True)

BENCH_HELP = "built-in bench name (sim) or a bench TOML file"
#: Backends whose camera `bench check` opens to read its identity and settings back (the others wait for a
#: person or software on the other side: a folder hand-off, or a device another program may be using).
CAMERAS_OPENED_BY_CHECK = ("sim", "basler")


@bench_app.command("check")
def bench_check(
    bench: str = typer.Option("sim", "--bench", help=BENCH_HELP),
    volts_text: str = typer.Option("75", "--volts", help="PZT peak voltage to size the generator amplitude for"),
    library: Path | None = typer.Option(None, "--visa-library", help=VISA_LIBRARY_HELP),
) -> None:
    """Connect, print each instrument's identity, the limits and the generator Vpp for 75 V; outputs stay off.

    Exits 2, before connecting, if --volts is above a limit that run-sweep checks (safety, amplifier, generator).
    """
    from labrig.bench_file import load_bench
    from labrig.drive_limits import check_pzt_volts
    from labrig.plan import SweepPlan
    from labrig.rig import Rig, check_plan

    config = load_bench(bench)
    target = volts(volts_text, "--volts")
    check_pzt_volts(config, target)
    check_plan(config, SweepPlan(volts=target, repeats=1))  # amplifier current over the default sweep
    rig = Rig(config, open_camera=config.camera.backend in CAMERAS_OPENED_BY_CHECK, visa_library=visa_library(library))
    failure: Exception | None = None
    try:
        with rig as opened:
            console.print(_check_table(opened, config, target))
    except USER_ERRORS as exc:  # reported here so that the output's state is the last line, as on success
        failure = exc
    finally:
        slow = _slow_replies(rig)
        if failure is not None:
            err_console.print(f"[bold red]error:[/] {escape(str(failure))}", highlight=False, soft_wrap=True)
        if slow:
            err_console.print(f"[yellow]{escape(slow)}[/]", highlight=False, soft_wrap=True)
        _print_output_state(rig)
    if failure is not None:
        raise typer.Exit(2)


def _check_table(opened: Rig, config: BenchConfig, target: float) -> Table:
    ids = opened.identities()
    table = Table(title=f"bench {config.name}", show_header=False)
    table.add_row("generator", ids.get("generator", "?"))
    table.add_row("resource", opened.generator.connection.name if opened.generator else "?")
    table.add_row("amplifier", ids["amplifier"])
    table.add_row("camera", ids.get("camera", f"{config.camera.backend} (opened at run time)"))
    for key, value in camera_details(opened).items():
        table.add_row(f"camera {key}", value)
    load = config.amplifier.generator_load_ohm
    table.add_row("generator load", "INF (high-Z)" if math.isinf(load) else f"{load:g} Ω")
    table.add_row("safety", f"≤ {config.safety.max_pzt_volts:g} V at the PZT, "
                            f"≤ {config.safety.max_drive_on_s:g} s drive-on per step")
    table.add_row("generator ceiling", f"{opened.vpp_ceiling:.4g} Vpp")
    vpp = opened.amplifier.generator_vpp_for(target)
    table.add_row(f"for {target:g} V at PZT", f"generator amplitude {vpp:.4g} Vpp "
                                             f"(gain {config.amplifier.gain_v_per_v:g} V/V)")
    if opened.generator is not None:
        median = opened.generator.connection.median_reply_s()
        if median is not None:
            table.add_row("reply time", f"median {median * 1e3:.3g} ms "
                                        f"(timeout {config.generator.timeout_s:g} s)")
    return table


#: A median reply above this fraction of the timeout is reported as slow.
SLOW_REPLY_FRACTION = 0.1


def _slow_replies(rig: Rig) -> str | None:
    """A one-line warning when the generator's median reply time is a large part of its timeout."""
    generator = rig.last_generator
    if generator is None:
        return None
    median = generator.connection.median_reply_s()
    timeout = rig.config.generator.timeout_s
    if median is None or median < SLOW_REPLY_FRACTION * timeout:
        return None
    return (f"slow replies: the generator's median reply took {median:.3g} s, {median / timeout:.0%} of the "
            f"{timeout:g} s timeout — check the link (cable, network load, a busy unit); a run would be slow and "
            "near timeouts")


def _print_output_state(rig: Rig) -> None:
    """The closing line: what is known of the generator's output."""
    from labrig.rig import FRONT_PANEL

    state = rig.safe_state
    if state == "off_confirmed":
        console.print("output: OFF (confirmed)")
    elif state == "never_switched_on":
        console.print("output: never switched on (no link to the generator was opened)")
    else:
        err_console.print(f"[bold red]output: OFF not confirmed — {FRONT_PANEL}[/]", soft_wrap=True)


def camera_details(opened: Rig) -> dict[str, str]:
    """Model, serial and settings: read back from the opened camera, else the settings it would be given."""
    if opened.camera is not None:
        return opened.camera.details()
    cam = opened.config.camera
    return {"model": f"{cam.backend} backend (not opened by bench check)", "serial": "?",
            "settings": ", ".join(f"{k} = {v}" for k, v in cam.model_dump(exclude={"backend"}).items())}


def safe(bench: str = typer.Option("sim", "--bench", help=BENCH_HELP),
         library: Path | None = typer.Option(None, "--visa-library", help=VISA_LIBRARY_HELP)) -> None:
    """Switch every output off (for use from another terminal, or after a crash); never blocked by the lock a
    running sweep holds on the generator. Exits 1, with the front-panel instruction, if OFF is not confirmed."""
    from labrig.bench_file import load_bench
    from labrig.rig import FRONT_PANEL, Rig, emergency_off

    config = load_bench(bench)
    if config.is_simulated:  # the sim bench's emulator lives only inside the process that started it
        with Rig(config, open_camera=False, visa_library=visa_library(library)) as opened:
            confirmed = opened.safe_off()
    else:
        confirmed = emergency_off(config, visa_library(library))
    if confirmed:
        console.print("generator output OFF (confirmed)")
    else:
        err_console.print(f"[bold red]{FRONT_PANEL}[/]")
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.add_typer(bench_app, name="bench")
    app.command("safe")(safe)
