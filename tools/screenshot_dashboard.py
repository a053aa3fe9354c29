"""Take the README's dashboard screenshot from a real closed-loop run.

1. ``hil run --duration 3`` (both nodes in one process over the in-process bus) into a run dir;
2. ``rerun --serve-web`` serves its ``controller.rrd`` + ``plant.rrd`` on 127.0.0.1 only
   (after ``rerun analytics disable``: the viewer must not send usage analytics);
3. headless Chromium (software WebGL via SwiftShader, no background network services,
   driven over its DevTools *pipe*, no debugging port) screenshots the web viewer;
4. every process started here is stopped by its own pid.

Usage::

    .venv/bin/python tools/screenshot_dashboard.py [--out docs/img/dashboard.png] [--run-dir DIR]
        [--duration 3] [--wait-s 40] [--reuse] [--native]

``--native`` uses the native viewer under Xvfb with its own ``--screenshot-to`` instead
of Chromium (needs Debian ``xvfb`` and ``mesa-vulkan-drivers``: the viewer renders with
Mesa's lavapipe Vulkan; Mesa's GL driver lacks the R32Float render target it needs).
Without a GPU prefer ``--native``: the web viewer on SwiftShader ingests so slowly that
after two minutes it had drawn only the first second of a 3 s run. ``--reuse`` screenshots
the recordings already in ``--run-dir``. The script prints what it ran and the image
size; look at the picture before committing it.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-default-apps",
    "--disable-extensions",
    "--metrics-recording-only",
    "--no-default-browser-check",
    "--hide-scrollbars",
    # WebGL without a GPU: SwiftShader (software).
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
)


def rerun_binary() -> str:
    """The packaged ``rerun`` executable (its Python wrapper would outlive a terminate)."""
    import rerun_cli

    return str(Path(rerun_cli.__file__).parent / "rerun")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_http(url: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2.0):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(f"{url} did not answer within {timeout_s:g} s") from None
            time.sleep(0.3)


@contextlib.contextmanager
def started(cmd: list[str], log: Path, env: dict[str, str] | None = None) -> Iterator[subprocess.Popen[bytes]]:
    """Run ``cmd`` for the duration of the block, then stop it (terminate, then kill) by its pid."""
    print("  $ " + " ".join(cmd), flush=True)
    with log.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        print(f"  stopped pid {proc.pid} ({Path(cmd[0]).name}), exit {proc.returncode}", flush=True)


def record_run(run_dir: Path, duration_s: float) -> list[Path]:
    cmd = [
        sys.executable,
        "-m",
        "hil",
        "run",
        "--duration",
        f"{duration_s:g}",
        "--run-dir",
        str(run_dir),
        "--viewer",
        "no",
        "--transport",
        "virtual",
    ]
    print("  $ " + " ".join(cmd), flush=True)
    subprocess.run(cmd, cwd=REPO, check=True)
    files = [run_dir / "controller.rrd", run_dir / "plant.rrd"]
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise FileNotFoundError(f"hil run left no recording: {', '.join(missing)}")
    return files


def image_stats(path: Path) -> str:
    from PIL import Image

    with Image.open(path) as img:
        rgb = img.convert("RGB")
        colours = rgb.getcolors(maxcolors=1 << 20)
        n_colours = len(colours) if colours is not None else 1 << 20
        return f"{rgb.width}x{rgb.height}, {n_colours} distinct colours"


class DevToolsPipe:
    """Chrome DevTools Protocol over ``--remote-debugging-pipe`` (fds 3 and 4 of the browser): no network port."""

    def __init__(self, cmd: list[str], log: Path) -> None:
        to_browser_r, self._to_browser_w = os.pipe()
        self._from_browser_r, from_browser_w = os.pipe()

        def wire_fds() -> None:  # in the child: the browser reads commands on 3 and answers on 4
            a, b = os.dup(to_browser_r), os.dup(from_browser_w)
            os.dup2(a, 3, inheritable=True)
            os.dup2(b, 4, inheritable=True)

        print("  $ " + " ".join(cmd), flush=True)
        with log.open("wb") as out:
            self.proc = subprocess.Popen(
                cmd, stdout=out, stderr=subprocess.STDOUT, preexec_fn=wire_fds, close_fds=False
            )
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._buffer = b""
        self._next_id = 0

    def call(self, method: str, params: dict[str, Any] | None = None, session: str | None = None) -> dict[str, Any]:
        self._next_id += 1
        request: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if session is not None:
            request["sessionId"] = session
        os.write(self._to_browser_w, json.dumps(request).encode() + b"\0")
        while True:
            while b"\0" in self._buffer:
                raw, self._buffer = self._buffer.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._next_id:
                    if "error" in reply:
                        raise RuntimeError(f"DevTools {method}: {reply['error']}")
                    return dict(reply.get("result", {}))
            chunk = os.read(self._from_browser_r, 1 << 20)
            if not chunk:
                raise EOFError(f"the browser closed the DevTools pipe during {method}")
            self._buffer += chunk

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.call("Browser.close")
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._to_browser_w)
        os.close(self._from_browser_r)
        print(f"  stopped pid {self.proc.pid} (chromium), exit {self.proc.returncode}", flush=True)


def save_at_size(src: Path, dst: Path, size: tuple[int, int]) -> None:
    """Copy the PNG, scaled down to ``size`` when the viewer rendered at a higher pixel density."""
    from PIL import Image

    with Image.open(src) as img:
        out = img.convert("RGB")
    if out.size[0] > size[0]:
        out = out.resize(size, Image.Resampling.LANCZOS)
    out.save(dst, optimize=True)


def screenshot_web(files: list[Path], out: Path, wait_s: float, size: tuple[int, int], work: Path) -> None:
    """Serve ``files`` with ``rerun --serve-web`` on loopback and screenshot the page with headless Chromium.

    ``--screenshot`` fires on the page's load event, long before the viewer's WebAssembly
    has started, so the page is driven over the DevTools pipe: navigate, then take a
    screenshot every 10 s from ``wait_s`` on until two in a row are identical (the viewer
    has loaded everything and stopped moving) or ``3 * wait_s`` has passed.
    """
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise FileNotFoundError("no chromium: apt-get install -y --no-install-recommends chromium")
    web_port, grpc_port = free_port(), free_port()
    viewer_cmd = [
        rerun_binary(),
        "--serve-web",
        "--bind",
        "127.0.0.1",
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
        *map(str, files),
    ]
    with started(viewer_cmd, work / "rerun-web.log"):
        wait_http(f"http://127.0.0.1:{web_port}/", 30.0)
        data_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        page = f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(data_url, safe='')}"
        profile = Path(tempfile.mkdtemp(prefix="chromium-profile-", dir=work))
        cmd = [
            chromium,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={profile}",
            f"--window-size={size[0]},{size[1]}",
            "--remote-debugging-pipe",
            "about:blank",
        ]
        browser = DevToolsPipe(cmd, work / "chromium.log")
        try:
            target = browser.call("Target.createTarget", {"url": "about:blank"})["targetId"]
            session = browser.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
            browser.call(
                "Emulation.setDeviceMetricsOverride",
                {"width": size[0], "height": size[1], "deviceScaleFactor": 1, "mobile": False},
                session,
            )
            t0 = time.monotonic()
            browser.call("Page.navigate", {"url": page}, session)
            time.sleep(wait_s)
            previous = b""
            while True:
                shot = base64.b64decode(browser.call("Page.captureScreenshot", {"format": "png"}, session)["data"])
                elapsed = time.monotonic() - t0
                print(f"  screenshot at {elapsed:.0f} s: {len(shot)} bytes", flush=True)
                out.write_bytes(shot)
                if shot == previous or elapsed > 3 * wait_s:
                    break
                previous = shot
                time.sleep(10.0)
        finally:
            browser.close()


def screenshot_native(files: list[Path], out: Path, wait_s: float, size: tuple[int, int], work: Path) -> None:
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        raise FileNotFoundError("no Xvfb: apt-get install -y --no-install-recommends xvfb")
    display = ":97"
    # The X pointer starts at the screen's centre: a screen twice the window's size keeps it off
    # the window (at the top-left corner), so no hover tooltip lands in the picture.
    with started(
        [xvfb, display, "-screen", "0", f"{2 * size[0] + 100}x{2 * size[1] + 100}x24", "-nolisten", "tcp"],
        work / "xvfb.log",
    ):
        time.sleep(1.0)
        # Mesa's lavapipe (Debian mesa-vulkan-drivers): its GL driver lacks R32Float render targets.
        env = {**os.environ, "DISPLAY": display}
        env.pop("WAYLAND_DISPLAY", None)
        cmd = [
            rerun_binary(),
            "--window-size",
            f"{size[0]}x{size[1]}",
            "--screenshot-to",
            str(out),
            "--renderer",
            "vulkan",
            "--bind",
            "127.0.0.1",
            "--port",
            str(free_port()),
            *map(str, files),
        ]
        with started(cmd, work / "rerun-native.log", env=env) as proc:
            proc.wait(wait_s + 60)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "img" / "dashboard.png")
    parser.add_argument("--run-dir", type=Path, default=None, help="reuse/keep the run here (default: a temp dir)")
    parser.add_argument("--reuse", action="store_true", help="do not run the loop again if --run-dir has recordings")
    parser.add_argument("--duration", type=float, default=3.0, help="closed-loop run length [s]")
    parser.add_argument("--wait-s", type=float, default=40.0, help="time the viewer gets to load and draw [s]")
    parser.add_argument("--size", default="1600x1000", help="window size WxH")
    parser.add_argument("--native", action="store_true", help="native viewer under Xvfb instead of Chromium")
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split("x"))
    work = Path(tempfile.mkdtemp(prefix="hil-screenshot-"))
    run_dir = args.run_dir or work / "run"
    print(f"screenshot_dashboard: work dir {work}", flush=True)
    subprocess.run([rerun_binary(), "analytics", "disable"], check=True)
    files = [run_dir / "controller.rrd", run_dir / "plant.rrd"]
    if not (args.reuse and all(f.exists() for f in files)):
        files = record_run(run_dir, args.duration)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = work / "dashboard.png"
    shot = screenshot_native if args.native else screenshot_web
    shot(files, tmp_out, args.wait_s, (width, height), work)
    if not tmp_out.exists():
        print(f"screenshot_dashboard: no image was written; see the logs in {work}", file=sys.stderr)
        return 1
    save_at_size(tmp_out, args.out, (width, height))
    print(f"screenshot_dashboard: {args.out} ({image_stats(args.out)})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
