"""Open a rerun recording (.rrd) in the rerun viewer, at its first disturbance.

Examples:
  magshield view out/demo/demo.rrd            # the native viewer (needs a display)
  magshield view out/demo/demo.rrd --web      # serves a web viewer here: open the printed URL
  magshield view out/demo/demo.rrd --summary  # no viewer: list entity paths and row counts
  magshield view out/demo/demo.rrd --at 15.5 --screenshot shot.png   # a picture, then quit

The native viewer opens paused with the time cursor on the recording's first disturbance (``--at``
picks another time); the web viewer opens with the time panel's selection there and loops in it.
Both servers listen on 127.0.0.1 only unless ``--bind`` says otherwise.

Without a display (no $DISPLAY / $WAYLAND_DISPLAY, e.g. over ssh) the native viewer cannot open:
use --web, and from your own machine forward BOTH ports (9090 serves the viewer page, 9876 the
data):  ssh -L 9090:127.0.0.1:9090 -L 9876:127.0.0.1:9876 USER@HOST  then open the printed URL.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

from magshield.interface import argtypes

#: Default ports: the viewer's data (gRPC) server and the web viewer's page server.
GRPC_PORT = 9876
WEB_PORT = 9090
#: How long to wait for a starting viewer to answer and load the file, s.
CONNECT_TIMEOUT_S = 60.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="the .rrd file to open")
    parser.add_argument("--web", action="store_true",
                        help="serve a web viewer (rerun --serve-web) instead of the native one")
    parser.add_argument("--summary", action="store_true",
                        help="print the entity paths and row counts; open no viewer")
    parser.add_argument("--bind", default="127.0.0.1",
                        help="address the servers listen on (default 127.0.0.1, this machine "
                        "only; 0.0.0.0 opens them to the network)")
    parser.add_argument("--port", type=argtypes.port, default=GRPC_PORT,
                        help=f"the viewer's data (gRPC) port (default {GRPC_PORT})")
    parser.add_argument("--web-port", type=argtypes.port, default=WEB_PORT,
                        help=f"the web viewer's page port (default {WEB_PORT}; with --web)")
    parser.add_argument("--at", type=argtypes.finite_float, default=None, metavar="SECONDS",
                        help="native viewer: open with the time cursor here (default: the "
                        "recording's first disturbance)")
    parser.add_argument("--screenshot", type=Path, default=None, metavar="PNG",
                        help="native viewer: save a screenshot of the whole window once loaded, "
                        "then close it")
    parser.add_argument("--window-size", default="1600x1000", metavar="WxH",
                        help="native viewer window size (default 1600x1000)")


def _has_display() -> bool:
    if sys.platform != "linux":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_executable() -> list[str]:
    """The rerun viewer binary itself (not a shell shim in front of it, so a process we start is
    the one we stop), else ``python -m rerun``."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32"
                                                 else "rerun")
        if exe.is_file() and sys.platform != "darwin":
            return [str(exe)]
    except ImportError:
        pass
    found = shutil.which("rerun")
    return [found] if found else [sys.executable, "-m", "rerun"]


def summary(path: Path) -> str:
    """Entity paths of an .rrd with their row counts and timelines (no viewer needed)."""
    from rerun.chunk import RrdReader

    from magshield.errors import RrdError

    rows: dict[str, int] = {}
    try:
        for chunk in RrdReader(str(path)).store().stream():
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    except (RuntimeError, OSError, ValueError) as e:  # rerun reports a bad file as RuntimeError
        msg = " ".join(str(e).split())
        raise RrdError(f"{path}: not a readable rerun recording ({msg}); expected an .rrd "
                       "written by magshield (truncated or corrupt?)") from None
    width = max((len(e) for e in rows), default=10)
    return "\n".join(f"{e.ljust(width)}  {n:6d} rows" for e, n in sorted(rows.items()))


def _is_loopback(bind: str) -> bool:
    try:
        return ipaddress.ip_address(bind).is_loopback
    except ValueError:
        return bind == "localhost"


def url_host(bind: str) -> str:
    """The host a browser should use for servers bound to ``bind``."""
    if bind in ("0.0.0.0", "::"):
        return socket.gethostname()
    return bind


def web_url(host: str, web_port: int, grpc_port: int) -> str:
    """The URL that opens the recording in the web viewer (not rerun's empty welcome page):
    ``http://HOST:WEB/?url=rerun%2Bhttp%3A%2F%2FHOST%3AGRPC%2Fproxy``."""
    data = f"rerun+http://{host}:{grpc_port}/proxy"
    return f"http://{host}:{web_port}/?url={urllib.parse.quote(data, safe='')}"


def ssh_advice(web_port: int, grpc_port: int) -> str:
    """How to reach loopback-bound servers from another machine: forward both ports."""
    return (f"ssh -L {web_port}:127.0.0.1:{web_port} -L {grpc_port}:127.0.0.1:{grpc_port} "
            f"USER@THIS-HOST")


def _start_time(path: Path, at: float | None) -> float | None:
    if at is not None:
        return at
    try:
        from ..rerun_log import read_properties

        t = read_properties(path).get("first_disturbance_s")
        return float(t) if t is not None else None
    except Exception:  # noqa: BLE001 - a recording without our properties opens at its default
        return None


def _drive_viewer(port: int, at: float | None, screenshot: Path | None,
                  proc: subprocess.Popen, proc_file_mb: float = 0.0,
                  settle_s_per_mb: float = 0.1) -> tuple[bool, str]:
    """Wait for the native viewer on ``port`` to load, put the cursor at ``at``, save a
    screenshot. Returns (ok, message)."""
    import rerun as rr

    deadline = time.monotonic() + CONNECT_TIMEOUT_S
    viewer, last, loaded = None, "", 0
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            viewer = viewer or rr.Viewer.connect(f"rerun+http://127.0.0.1:{port}/proxy")
            state = viewer.get_state()
            ok = bool(state.recordings) and all(r.timelines for r in state.recordings) \
                and not state.loading
            loaded = loaded + 1 if ok else 0
            if loaded >= 2:  # loaded on two polls in a row
                break
        except Exception as e:  # noqa: BLE001 - not up yet
            viewer, last = None, str(e)
        time.sleep(1.0)
    else:
        return False, f"the viewer did not answer on port {port} ({last or 'it exited'})"
    if at is not None:
        viewer.set_time("time", duration=at, play_state="paused")
    if screenshot is None:
        return True, ""
    # Let it index the chunks and paint the views at that time (a software rasteriser takes
    # about a second per 10 MB of recording).
    time.sleep(3.0 + settle_s_per_mb * proc_file_mb)
    reports = [f"{v.name}: {r.severity}: {r.summary}" for v in viewer.get_state().views
               for r in v.reports]
    screenshot.parent.mkdir(parents=True, exist_ok=True)
    viewer.save_screenshot(str(screenshot.resolve()))
    return True, "\n".join(reports)


def run(args: argparse.Namespace) -> int:
    path: Path = args.path
    if not path.exists():
        print(f"magshield view: {path}: no such file", file=sys.stderr)
        return 2
    if path.suffix != ".rrd":
        print(f"magshield view: {path}: expected a rerun recording ending in .rrd", file=sys.stderr)
        return 2
    if args.summary:
        print(summary(path))
        return 0
    at = _start_time(path, args.at)
    exe = rerun_executable()
    if args.web:
        cmd = [*exe, "--serve-web", "--bind", args.bind, "--port", str(args.port),
               "--web-viewer-port", str(args.web_port), str(path)]
        url = web_url(url_host(args.bind), args.web_port, args.port)
        print(f"serving a web viewer on {args.bind} (Ctrl-C stops it); open\n  {url}")
        if at is not None:
            print(f"The time panel's selection starts at the first disturbance ({at:.2f} s); "
                  f"playback loops there (the loop button plays it all).")
        if _is_loopback(args.bind):
            print(f"From another machine, forward both ports (the page and the data) and open the "
                  f"URL there:\n  {ssh_advice(args.web_port, args.port)}")
        else:
            print(f"Listening on {args.bind}: anyone who can reach this machine on ports "
                  f"{args.web_port} and {args.port} can open the recording.")
        sys.stdout.flush()
        return _wait(subprocess.Popen(cmd))
    if not _has_display():
        print(
            f"magshield view: no display here ($DISPLAY and $WAYLAND_DISPLAY are unset), so the "
            f"native viewer cannot open.\n  - on a machine with a display: magshield view {path} "
            f"(or rerun {path})\n  - or serve a web viewer from here: magshield view {path} --web "
            f"and forward both ports: {ssh_advice(args.web_port, args.port)}\n"
            f"  - or list its contents: magshield view {path} --summary", file=sys.stderr)
        return 1
    cmd = [*exe, "--bind", args.bind, "--port", str(args.port), "--window-size",
           args.window_size, str(path)]
    proc = subprocess.Popen(cmd)

    def drive() -> int:
        ok, msg = _drive_viewer(args.port, at, args.screenshot, proc,
                                proc_file_mb=path.stat().st_size / 1e6)
        if not ok:
            print(f"magshield view: {msg}; it opens at its default time", file=sys.stderr)
        elif msg:
            print(f"the viewer reported:\n{msg}", file=sys.stderr)
        if args.screenshot is None:
            return proc.wait()
        if ok:
            print(f"screenshot: {args.screenshot}")
        return 0 if ok else 1

    return _wait(proc, drive)


def _wait(proc: subprocess.Popen, body=None) -> int:
    """Run ``body`` (default: wait for ``proc``) and return its status; on the way out (done, an
    error, Ctrl-C or SIGTERM) stop the viewer process we started, so none is left behind."""
    import signal

    def on_term(signum, frame):  # noqa: ARG001 - signal handler signature
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        return body() if body is not None else proc.wait()
    except KeyboardInterrupt:
        return 130
    finally:
        signal.signal(signal.SIGTERM, old)
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
