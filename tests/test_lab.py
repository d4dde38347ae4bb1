"""`make lab`: JupyterLab for a newcomer, as root or not, with or without a display.

The real target is run from a shell environment that has none of the Makefile's exports,
so the checks show that `make lab` itself sets up what a kernel needs: the venv's Python
and the pinned CPU code path and thread count that `make test` uses.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import threading
import time
import uuid
from pathlib import Path

import pytest
import requests
import websocket

from patrolbook import repro

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = REPO / ".venv" / "bin"
# Variables a make run exports or inherits from the outer make: a newcomer's shell has none.
MAKE_EXPORTS = set(repro.PINNING_ENV) | {
    "MPLBACKEND", "VIRTUAL_ENV", "JUPYTER_PREFER_ENV_PATH", "PYDEVD_DISABLE_FILE_VALIDATION",
    "MAKEFLAGS", "MFLAGS", "MAKELEVEL", "MAKEOVERRIDES", "DISPLAY", "WAYLAND_DISPLAY",
}


def newcomer_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in MAKE_EXPORTS}
    path = [p for p in env.get("PATH", "").split(os.pathsep) if Path(p) != VENV_BIN]
    env["PATH"] = os.pathsep.join(path)
    env.update(extra)
    return env


def fake_id(tmp_path: Path, uid: int) -> str:
    """A PATH entry whose `id -u` prints `uid`, so both sides of the root test are seen."""
    bin_dir = tmp_path / f"uid{uid}"
    bin_dir.mkdir()
    (bin_dir / "id").write_text(f"#!/bin/sh\necho {uid}\n")
    (bin_dir / "id").chmod(0o755)
    return str(bin_dir)


def dry_run_lab(env: dict[str, str], *make_args: str) -> str:
    out = subprocess.run(["make", "-n", "-s", "-C", str(REPO), "lab", *make_args], env=env,
                         capture_output=True, text=True, timeout=60, check=True)
    lines = [ln for ln in out.stdout.splitlines() if "jupyter lab" in ln]
    assert len(lines) == 1, out.stdout
    return lines[0]


@pytest.mark.parametrize("uid", [0, 1000])
def test_allow_root_only_for_root(tmp_path, uid):
    env = newcomer_env()
    env["PATH"] = fake_id(tmp_path, uid) + os.pathsep + env["PATH"]
    cmd = dry_run_lab(env)
    assert ("--allow-root" in cmd) == (uid == 0), cmd


def test_no_browser_without_display_and_lab_args_pass_through():
    headless = dry_run_lab(newcomer_env(), "LAB_ARGS=--port=8123 --ip=0.0.0.0")
    assert "--no-browser" in headless
    assert headless.rstrip().endswith("--port=8123 --ip=0.0.0.0"), headless
    with_display = dry_run_lab(newcomer_env(DISPLAY=":0"))
    assert "--no-browser" not in with_display


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """`make lab` in a subprocess, its output collected by a thread."""

    def __init__(self, port: int, runtime_dir: Path, threads: int):
        env = newcomer_env(JUPYTER_RUNTIME_DIR=str(runtime_dir))
        args = f"LAB_ARGS=--port={port} --port-retries=0 --ip=127.0.0.1"
        self.proc = subprocess.Popen(
            ["make", "-C", str(REPO), "lab", f"THREADS={threads}", args], env=env,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
        self.output: list[str] = []
        threading.Thread(target=self._collect, daemon=True).start()

    def _collect(self) -> None:
        for line in self.proc.stdout:
            self.output.append(line)

    def wait_for_url(self, port: int, timeout: float = 120) -> str:
        pattern = re.compile(rf"http://127\.0\.0\.1:{port}/lab\?token=([0-9a-f]+)")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.output):
                if m := pattern.search(line):
                    return m.group(1)
            if self.proc.poll() is not None:
                break
            time.sleep(0.2)
        pytest.fail("make lab printed no URL with a token:\n" + "".join(self.output))

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()


def execute(base: str, token: str, kernel_id: str, code: str, timeout: float = 120) -> str:
    """Run `code` in the kernel over the server's websocket; return its stdout."""
    ws = websocket.create_connection(
        f"ws://{base}/api/kernels/{kernel_id}/channels?token={token}", timeout=timeout)
    msg_id = uuid.uuid4().hex
    ws.send(json.dumps({
        "header": {"msg_id": msg_id, "msg_type": "execute_request", "username": "test",
                   "session": uuid.uuid4().hex, "version": "5.3"},
        "parent_header": {}, "metadata": {}, "channel": "shell", "buffers": [],
        "content": {"code": code, "silent": False, "store_history": False,
                    "user_expressions": {}, "allow_stdin": False, "stop_on_error": True},
    }))
    stdout = []
    try:
        while True:
            msg = json.loads(ws.recv())
            if msg.get("parent_header", {}).get("msg_id") != msg_id:
                continue
            kind, content = msg["msg_type"], msg["content"]
            if kind == "stream" and content["name"] == "stdout":
                stdout.append(content["text"])
            elif kind == "error":
                pytest.fail("the cell failed: " + "\n".join(content["traceback"]))
            elif kind == "status" and content["execution_state"] == "idle":
                return "".join(stdout)
    finally:
        ws.close()


def wait_until_serving(base: str, token: str, timeout: float = 120) -> None:
    """The URL is printed as the server starts; on a loaded machine the first request may
    still find nobody listening, so poll the status endpoint before going on."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            requests.get(f"http://{base}/api/status", params={"token": token}, timeout=10).raise_for_status()
            return
        except requests.RequestException:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


CELL = "import sys\nfrom patrolbook import repro\nrepro.report()\nprint('executable', sys.executable)"


def test_make_lab_kernel_sees_the_pinned_environment(tmp_path):
    # THREADS=1, not the default 2: on a 2-core machine torch picks 2 threads by itself,
    # so only a non-default value shows that the Makefile's setting reached the kernel.
    port, threads = free_port(), 1
    server = Server(port, tmp_path / "runtime", threads)
    try:
        token = server.wait_for_url(port)
        base = f"127.0.0.1:{port}"
        wait_until_serving(base, token)
        r = requests.post(f"http://{base}/api/kernels", params={"token": token},
                          json={"name": "python3"}, timeout=60)
        r.raise_for_status()
        out = execute(base, token, r.json()["id"], CELL)
        requests.post(f"http://{base}/api/shutdown", params={"token": token}, timeout=30)
        server.proc.wait(timeout=60)
    finally:
        server.stop()
    rows = dict(line.split(None, 1) for line in out.splitlines() if line.strip())
    assert Path(rows["executable"]).parent == VENV_BIN, rows["executable"]
    assert rows["pinning_env_complete"] == "True", out
    assert rows["torch_threads"] == str(threads), out
    assert rows["numpy_X86_V4"] == "False", out
    expected = "AVX2" if rows["numpy_AVX2"] == "True" else rows["torch_cpu_capability"]
    assert rows["torch_cpu_capability"] == expected and "AVX512" not in expected, out
    assert server.proc.returncode == 0, "".join(server.output)
