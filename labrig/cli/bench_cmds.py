"""`labrig bench check` and `labrig safe`: connect, identify, show limits, and leave every output off."""

from __future__ import annotations

import math

import typer
from rich.table import Table

from labrig.rig import FRONT_PANEL, Rig, emergency_off
from labrig.bench_file import load_bench
from labrig.cli.common import console, err_console, volts

bench_app = typer.Typer(help="Check a bench's instruments and limits.", no_args_is_help=True)

BENCH_HELP = "built-in bench name (sim) or a bench TOML file"


@bench_app.command("check")
def bench_check(
    bench: str = typer.Option("sim", "--bench", help=BENCH_HELP),
    volts_text: str = typer.Option("75", "--volts", help="PZT peak voltage to size the generator amplitude for"),
) -> None:
    """Connect, print each instrument's identity, the limits and the generator Vpp for 75 V; outputs stay off."""
    config = load_bench(bench)
    target = volts(volts_text, "--volts")
    with Rig(config, open_camera=config.camera.backend == "sim") as opened:
        ids = opened.identities()
        table = Table(title=f"bench {config.name}", show_header=False)
        table.add_row("generator", ids.get("generator", "?"))
        table.add_row("resource", opened.generator.connection.name if opened.generator else "?")
        table.add_row("amplifier", ids["amplifier"])
        table.add_row("camera", ids.get("camera", f"{config.camera.backend} (opened at run time)"))
        load = config.amplifier.generator_load_ohm
        table.add_row("generator load", "INF (high-Z)" if math.isinf(load) else f"{load:g} Ω")
        table.add_row("safety", f"≤ {config.safety.max_pzt_volts:g} V at the PZT, "
                                f"≤ {config.safety.max_drive_on_s:g} s drive-on per step")
        table.add_row("generator ceiling", f"{opened.vpp_ceiling:.4g} Vpp")
        vpp = opened.amplifier.generator_vpp_for(target)
        table.add_row(f"for {target:g} V at PZT", f"generator amplitude {vpp:.4g} Vpp "
                                                 f"(gain {config.amplifier.gain_v_per_v:g} V/V)")
        off = opened.safe_off()
        table.add_row("output", "OFF (confirmed)" if off else "OFF sent, not confirmed")
        console.print(table)


def safe(bench: str = typer.Option("sim", "--bench", help=BENCH_HELP)) -> None:
    """Switch every output off (for use from another terminal, or after a crash); never blocked by the lock a
    running sweep holds on the generator. Exits 1, with the front-panel instruction, if OFF is not confirmed."""
    config = load_bench(bench)
    if config.is_simulated:  # the sim bench's emulator lives only inside the process that started it
        with Rig(config, open_camera=False) as opened:
            confirmed = opened.safe_off()
    else:
        confirmed = emergency_off(config)
    if confirmed:
        console.print("generator output OFF (confirmed)")
    else:
        err_console.print(f"[bold red]{FRONT_PANEL}[/]")
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.add_typer(bench_app, name="bench")
    app.command("safe")(safe)
