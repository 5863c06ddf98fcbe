"""A fork server for robot processes: import once, fork each robot.

Starting a robot process costs about 0.2 s of CPU before it does anything: the interpreter,
then importing Zenoh's bindings, msgpack and the project's modules. 250 robots on 2 cores
spent most of their 30 s start-up there. The launcher therefore starts one server process
(``python -m node.forkserver``) that imports what a robot needs and then, for each request,
forks a child that runs ``node.proc.main`` with the request's arguments. The server never opens
a Zenoh session and starts no thread, so nothing but the one thread it forks from exists in
the parent (forking a process with Zenoh's runtime threads would be unsafe: DESIGN.md section
10). Children share the imported modules' memory copy-on-write.

Protocol, one JSON object per line: the launcher writes ``{"argv": [...], "log": path}``; the
server answers ``{"pid": N}`` (or ``{"error": "..."}``) in request order and, whenever a child
ends, ``{"exit": N, "code": C}`` (C as :attr:`subprocess.Popen.returncode`: negative for a
signal). The server ends when its input closes and every child has ended. ``{"kill": S}`` sends
signal S to every child it has (the launcher's way out when it is interrupted or fails: a
child whose pid it had not read yet would otherwise be left running). A child dies with the
server (``PR_SET_PDEATHSIG``): nobody would report its exit.

The launcher side is :class:`ForkServer`, whose :meth:`ForkServer.spawn` returns a
:class:`Forked` that behaves like the few :class:`subprocess.Popen` methods the launcher uses.
"""

from __future__ import annotations

import gc
import json
import os
import select
import signal
import subprocess
import sys
import threading
from pathlib import Path


PRELOAD = ("msgpack", "zenoh", "node.proc", "node.robot", "node.transport.zenoh_bus")


def _preload() -> None:
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)


def _die_with_parent(parent: int) -> None:
    """Linux: SIGKILL when the process that forked this one ends (if it already has, now)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # (not Linux)
        return
    if os.getppid() != parent:
        os._exit(1)


def _child(argv: list[str], log: str, fds: tuple[int, ...], parent: int) -> None:
    """In the forked child: logs to ``log``, runs the command, never returns."""
    code = 1
    try:
        _die_with_parent(parent)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # (blocked in the server: ForkServer)
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # (Ctrl-C: as a fresh interpreter)
        out = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)  # (over the server's request and answer pipes)
        os.dup2(out, 1)
        os.dup2(out, 2)
        for fd in {*fds, out, null} - {0, 1, 2}:
            os.close(fd)
        sys.stdin = open(0, closefd=False)
        sys.stdout = open(1, "w", buffering=1, closefd=False)
        sys.stderr = open(2, "w", buffering=1, closefd=False)
        sys.argv = ["python -m node.proc", *argv]
        from .proc import main

        code = main(argv)
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    except BaseException:  # a robot's crash is its own, never the server's
        import traceback

        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code if isinstance(code, int) else 1)


def serve() -> int:
    """The server's loop (``python -m node.forkserver``)."""
    # Ctrl-C reaches the whole process group: the robots stop on it, the server outlives them
    # to report their exits
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _preload()
    # what was imported moves to the collector's permanent generation: a child's collections
    # then never walk it, so its pages stay shared with the server's (copy-on-write)
    gc.collect()
    gc.freeze()
    rfd, wfd = os.pipe()
    os.set_blocking(rfd, False)
    os.set_blocking(wfd, False)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # (a handler, so that the wake-up fd is written)
    signal.set_wakeup_fd(wfd)
    inp, out = sys.stdin.buffer, sys.stdout
    stdin_fd = inp.fileno()
    children: set[int] = set()
    me = os.getpid()
    buf = b""
    open_input = True

    def say(obj: dict) -> None:
        try:
            out.write(json.dumps(obj) + "\n")
            out.flush()
        except OSError:  # the launcher is gone: nobody to tell, children still to reap
            pass

    def reap() -> None:
        while children:
            try:
                pid, status, use = os.wait4(-1, os.WNOHANG)
            except ChildProcessError:
                children.clear()
                return
            if pid == 0:
                return
            children.discard(pid)
            # (its CPU time, for mrta bench: what a robot process cost, start-up included)
            say({"exit": pid, "code": os.waitstatus_to_exitcode(status),
                 "cpu_s": round(use.ru_utime + use.ru_stime, 6)})

    while open_input or children:
        ready, _, _ = select.select([rfd] + ([stdin_fd] if open_input else []), [], [])
        if rfd in ready:
            try:
                while os.read(rfd, 512):
                    pass
            except BlockingIOError:
                pass
            reap()
        if stdin_fd in ready:
            chunk = os.read(stdin_fd, 65536)
            if not chunk:
                open_input = False
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                try:
                    req = json.loads(line)
                    if "kill" in req:
                        for pid in children:
                            try:
                                os.kill(pid, int(req["kill"]))
                            except ProcessLookupError:
                                pass
                        continue
                    argv, log = [str(a) for a in req["argv"]], str(req["log"])
                except (ValueError, KeyError, TypeError) as e:
                    say({"error": f"bad request: {e}"})
                    continue
                pid = os.fork()
                if pid == 0:
                    _child(argv, log, (rfd, wfd), me)
                children.add(pid)
                say({"pid": pid})
        reap()
    return 0


class Forked:
    """A child of the fork server, as the launcher sees it: the subset of Popen it uses."""

    def __init__(self, server: "ForkServer", pid: int):
        self._server, self.pid = server, pid
        self.returncode: int | None = None
        self.cpu_s: float | None = None  # user + system CPU seconds, once it has ended

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        with self._server.cond:
            if not self._server.cond.wait_for(lambda: self.returncode is not None, timeout):
                raise subprocess.TimeoutExpired(f"robot process {self.pid}", timeout or 0)
        return self.returncode  # type: ignore[return-value]

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)


class ForkServer:
    """The launcher's end: starts the server, forks robots through it, learns their exits."""

    def __init__(self, env: dict[str, str] | None = None):
        # Ctrl-C reaches the whole process group, and the server would take it while it starts,
        # before serve() ignores it (a KeyboardInterrupt traceback on the user's terminal): it
        # starts with SIGINT blocked (a mask outlives exec), and its children unblock it
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "node.forkserver"], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, env=env)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        self.cond = threading.Condition()
        self._replies: list[dict] = []
        self._children: dict[int, Forked] = {}
        self._exits: dict[int, tuple[int, float | None]] = {}
        self._reader = threading.Thread(target=self._read, name="forkserver", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:  # type: ignore[union-attr]
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            with self.cond:
                if "exit" in msg:
                    child = self._children.get(msg["exit"])
                    if child is not None:
                        child.returncode, child.cpu_s = msg["code"], msg.get("cpu_s")
                    else:
                        self._exits[msg["exit"]] = (msg["code"], msg.get("cpu_s"))
                else:
                    self._replies.append(msg)
                self.cond.notify_all()
        with self.cond:  # the server is gone: its children cannot be reaped any more
            for child in self._children.values():
                if child.returncode is None:
                    child.returncode = -signal.SIGKILL
            self._replies.append({"error": "the fork server ended"})
            self.cond.notify_all()

    def spawn(self, argv: list[str], log: Path, timeout_s: float = 60.0) -> Forked:
        """Fork a child running ``python -m node.proc <argv>``, its output in ``log``."""
        with self.cond:
            self.proc.stdin.write((json.dumps({"argv": argv, "log": str(log)}) + "\n").encode())  # type: ignore
            self.proc.stdin.flush()  # type: ignore[union-attr]
            try:
                answered = self.cond.wait_for(lambda: self._replies, timeout_s)
            except BaseException:  # (Ctrl-C) the request is out: know the child, to stop it too
                if self.cond.wait_for(lambda: self._replies, 5):
                    try:
                        self._take(self._replies.pop(0))
                    except RuntimeError:  # (it refused: nothing to stop)
                        pass
                raise
            if not answered:
                raise RuntimeError("the fork server did not answer")
            return self._take(self._replies.pop(0))

    def _take(self, msg: dict) -> Forked:
        """The server's answer to a request: the child it forked (under ``cond``)."""
        if "pid" not in msg:
            raise RuntimeError(msg.get("error", "the fork server refused"))
        child = self._children[msg["pid"]] = Forked(self, msg["pid"])
        if msg["pid"] in self._exits:  # (ended before its pid was read)
            child.returncode, child.cpu_s = self._exits.pop(msg["pid"])
        return child

    def kill_all(self, sig: int = signal.SIGKILL) -> None:
        """Signal every child the server has, known here or not (see the module's protocol)."""
        try:
            with self.cond:
                self.proc.stdin.write((json.dumps({"kill": int(sig)}) + "\n").encode())  # type: ignore
                self.proc.stdin.flush()  # type: ignore[union-attr]
        except (OSError, ValueError):  # (the server is gone, or its input closed)
            pass

    def close(self) -> None:
        """No more children; the server ends once every child has."""
        try:
            self.proc.stdin.close()  # type: ignore[union-attr]
        except OSError:
            pass
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=5)  # (every exit it reported is taken)

    def cpu_s(self) -> float | None:
        """User + system CPU seconds of every child that has ended (None if none has said)."""
        with self.cond:
            got = [c.cpu_s for c in self._children.values() if c.cpu_s is not None]
        return round(sum(got), 3) if got else None


if __name__ == "__main__":
    raise SystemExit(serve())
