"""`labrig live SESSION`: the live page for any session, from its folder alone, read-only."""

from __future__ import annotations

import threading
from pathlib import Path

import typer

from labrig.cli.common import SESSION_HELP, SESSIONS_DIR_HELP, console
from labrig.errors import ConfigError


def live(
    session_ref: str = typer.Argument(..., metavar="SESSION", help=SESSION_HELP + " (running or finished)"),
    port: int = typer.Option(8765, "--port", help="TCP port of the page (0: any free port)"),
    host: str = typer.Option("127.0.0.1", "--host", help="address to listen on; not loopback exposes the page"),
    sessions_dir: Path = typer.Option(Path("sessions"), "--sessions-dir", help=SESSIONS_DIR_HELP),
) -> None:
    """Serve a read-only live page of a session: progress, speeds against the model, latest frame, log."""
    try:
        from labrig.live.app import create_app
        from labrig.live.folder import SessionFolder
        from labrig.live.server import LiveServer, bind, is_loopback
    except ImportError as exc:
        raise ConfigError(f"labrig live needs the live extra ({exc.name} is not installed)",
                          "install it with: pip install 'labrig[live]'") from None
    from labrig.session.find import resolve_session

    folder = SessionFolder(resolve_session(session_ref, sessions_dir))
    server = LiveServer(create_app(folder), bind(host, port))
    with server:
        if not is_loopback(host):
            console.print(f"[bold yellow]warning[/]: listening on {host}: anyone who can reach this machine can "
                          "watch this session")
        console.print(f"live view of [bold]{folder.path}[/] (read-only): {server.url}  — Ctrl-C to stop serving")
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            console.print("stopped serving")


def register(app: typer.Typer) -> None:
    app.command("live")(live)
