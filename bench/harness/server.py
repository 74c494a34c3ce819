"""Helpers shared by tests and benchmarks: a real `ssao-service serve` process on loopback."""

from __future__ import annotations

from pathlib import Path


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def processes() -> dict[int, tuple[int, float]]:
    """Every process's parent and CPU seconds so far (user + system), from Linux's /proc."""
    import os

    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue  # gone meanwhile
        # the command name (field 2) is in parentheses and may hold spaces: split after its last ')'
        fields = text.rsplit(")", 1)[1].split()
        out[int(stat.parent.name)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick)
    return out


class ServerProcess:
    """A real `ssao-service serve` on loopback, as a user runs it; stopped with SIGTERM (graceful)."""

    def __init__(self, **settings: object) -> None:
        import os
        import subprocess
        import sys
        import tempfile

        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "SSAO_HOST": "127.0.0.1", "SSAO_PORT": str(self.port), "SSAO_LOG_LEVEL": "warning"}
        env.update({f"SSAO_{k.upper()}": str(v) for k, v in settings.items()})
        exe = Path(sys.executable).with_name("ssao-service")
        # Output goes to a file, not a pipe: a pipe nobody reads fills up and blocks a chatty server.
        self._log = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115  (lives as long as the server)
        self.proc = subprocess.Popen(
            [str(exe), "serve"], env=env, stdout=self._log, stderr=subprocess.STDOUT, text=True
        )

    def wait_ready(self, timeout: float = 60.0) -> ServerProcess:
        import time

        import httpx

        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited early:\n{self.output()}")
            try:
                if httpx.get(self.url + "/readyz", timeout=1).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError("server did not become ready")

    def output(self) -> str:
        """Everything the server printed so far (its JSON log lines)."""
        self._log.flush()
        self._log.seek(0)
        return self._log.read()

    def stop(self, timeout: float = 30.0) -> int:
        import signal
        import subprocess

        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def cpu_seconds(self) -> tuple[float, float]:
        """CPU seconds (user + system) used so far by the server process itself and by its live descendants
        (the GL and bake workers): what a render costs the machine, not its latency."""
        procs = processes()
        children: dict[int, list[int]] = {}
        for pid, (ppid, _) in procs.items():
            children.setdefault(ppid, []).append(pid)
        todo, workers = list(children.get(self.proc.pid, [])), 0.0
        while todo:
            pid = todo.pop()
            workers += procs[pid][1]
            todo += children.get(pid, [])
        return procs.get(self.proc.pid, (0, 0.0))[1], workers

    def __enter__(self) -> ServerProcess:
        return self.wait_ready()

    def __exit__(self, *exc: object) -> None:
        self.stop()
