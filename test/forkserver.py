"""Guard nodes for the tests, forked from a server that has imported them.

A node that starts, answers a few commands and stops takes about 0.45 s
of CPU here, and 0.26 s of it is Python starting and importing numpy,
rclpy, the messages and the package, the same work in every one of the
suite's thirty-odd node processes.  :func:`start_node` takes the same
arguments as :func:`fpm_guard.ros.client.start_node` and returns a
Popen-like handle, but forks the node from a server (one per test
process) that has done those imports and nothing else: no rclpy context,
no DDS participant, no thread.  The child then takes its own stdin,
stdout, stderr, working directory, environment and ``sys.argv``, and runs
:func:`fpm_guard.ros.start.main`, as ``python -m fpm_guard.ros`` does.
From ``rclpy.init`` on, the node is its own process, with its own
participant, exit status and signals.

The tests of the start itself (signals while numpy and rclpy load, a
signal once the node is ready, the console script, colcon, launch) start
the node as users do, with :func:`fpm_guard.ros.client.start_node`.
``FPM_GUARD_TEST_FORK=0`` makes :func:`start_node` that function too.

The server is this file run as a script (``python forkserver.py PATH``):
it listens on a Unix socket at PATH, receives ``(argv, env, cwd)`` and
three file descriptors per request (SCM_RIGHTS), forks, answers the
child's pid and, when the child ends (a pidfd), its wait status.  It
exits when its stdin (a pipe from the test process) closes.
"""

import atexit
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import time

#: The environment variables that may differ between the server and the
#: node it forks (pytest sets this one for every test; nothing reads it).
#: Any other difference, a variable that numpy, the loader or the package
#: may read while importing, starts the node as users do instead.
_IGNORED = frozenset({'PYTEST_CURRENT_TEST'})

_server = None


class _Server:
    """The fork server of this process (started on first use)."""

    def __init__(self, env):
        self.env = dict(env)
        self.dir = tempfile.mkdtemp(prefix='fpm_guard_fork_')
        self.path = os.path.join(self.dir, 'socket')
        self.log = os.path.join(self.dir, 'server.log')
        with open(self.log, 'w') as log:
            self.proc = subprocess.Popen(
                [sys.executable, os.path.abspath(__file__), self.path],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log,
                env=self.env)
        line = self.proc.stdout.readline()
        if line != b'ready\n':
            self.proc.wait(timeout=10)
            with open(self.log) as f:
                raise RuntimeError(f'fork server did not start: {f.read()}')
        atexit.register(self.close)

    def close(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()         # the server's end of input
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc.stdout.close()
        for name in (self.path, self.log):
            if os.path.exists(name):
                os.unlink(name)
        os.rmdir(self.dir)


def _target(value, default_fd):
    """Return ``(fd for the child, fd we keep or None, we close it)``."""
    if value is subprocess.PIPE:
        r, w = os.pipe()
        return w, r, True
    if value is subprocess.DEVNULL:
        return os.open(os.devnull, os.O_RDWR), None, True
    if value is None:
        return default_fd, None, False
    if isinstance(value, int):
        return value, None, False
    return value.fileno(), None, False


class ForkedNode:
    """A node forked by the server: the part of ``Popen`` the tests use.

    ``pid``, ``returncode``, ``args``, ``stdout`` and ``stderr`` (text
    files for pipes), :meth:`poll`, :meth:`wait`, :meth:`communicate`
    (resumable after its timeout, as Popen's), :meth:`send_signal`,
    :meth:`terminate` and :meth:`kill`.
    """

    def __init__(self, server, args, env, stdout, stderr):
        self.args = args
        self.returncode = None
        stdin = os.open(os.devnull, os.O_RDONLY)
        out, out_r, out_close = _target(stdout, 1)
        err, err_r, err_close = _target(stderr, 2)
        request = json.dumps({'argv': args, 'env': env, 'cwd': os.getcwd()})
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self._sock.connect(server.path)
            socket.send_fds(self._sock, [request.encode()],
                            [stdin, out, err])
        finally:
            os.close(stdin)
            for fd, close in ((out, out_close), (err, err_close)):
                if close:
                    os.close(fd)
        self.pid = int(self._sock.recv(64))
        self.stdout = open(out_r, 'r') if out_r is not None else None
        self.stderr = open(err_r, 'r') if err_r is not None else None
        self._read = {}         # fd -> bytes read by communicate()
        self._texts = {}        # stdout/stderr -> what communicate() read

    def _status(self, timeout):
        """Take the wait status if it came within ``timeout`` (s)."""
        if self.returncode is None:
            ready = selectors.DefaultSelector()
            ready.register(self._sock, selectors.EVENT_READ)
            try:
                if not ready.select(timeout):
                    return None
            finally:
                ready.close()
            status = self._sock.recv(64)
            self._sock.close()
            if not status:
                raise RuntimeError(
                    f'the fork server ended before node {self.pid}')
            status = int(status)
            self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def poll(self):
        return self._status(0)

    def wait(self, timeout=None):
        if self._status(timeout) is None:
            raise subprocess.TimeoutExpired(self.args, timeout)
        return self.returncode

    def send_signal(self, sig):
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self):
        self.send_signal(signal.SIGTERM)

    def kill(self):
        self.send_signal(signal.SIGKILL)

    def communicate(self, input=None, timeout=None):  # noqa: A002 - Popen
        """Read stdout and stderr to their ends, then wait; as Popen's."""
        if input is not None:
            raise ValueError('the node reads no input')
        files = [f for f in (self.stdout, self.stderr)
                 if f is not None and not f.closed]
        deadline = None if timeout is None else time.monotonic() + timeout
        with selectors.DefaultSelector() as sel:
            for f in files:
                self._read.setdefault(f.fileno(), b'')
                sel.register(f.fileno(), selectors.EVENT_READ, f)
            while sel.get_map():
                left = None if deadline is None else max(
                    0.0, deadline - time.monotonic())
                events = sel.select(left)
                if not events:
                    raise subprocess.TimeoutExpired(self.args, timeout)
                for key, _ in events:
                    chunk = os.read(key.fd, 65536)
                    if chunk:
                        self._read[key.fd] += chunk
                    else:
                        sel.unregister(key.fd)
        texts = []
        for f in (self.stdout, self.stderr):
            if f is None:
                texts.append(None)
                continue
            if not f.closed:
                data = self._read.pop(f.fileno(), b'')
                self._texts[f] = _text(data, f.encoding)
                f.close()
            texts.append(self._texts[f])
        left = None if deadline is None else max(
            0.0, deadline - time.monotonic())
        self.wait(left)
        return tuple(texts)


def _text(data, encoding):
    """Decode as Popen's text mode does (universal newlines)."""
    return data.decode(encoding).replace('\r\n', '\n').replace('\r', '\n')


def start_node(ros_args=(), env=None, module='fpm_guard.ros', **kwargs):
    """Start the guard node, forked from the server when it can be.

    The same arguments and defaults as
    :func:`fpm_guard.ros.client.start_node`; the real start when forking
    is off, the module is not the node's, ``kwargs`` holds more than
    ``stdout`` and ``stderr``, or the environment differs from the
    server's in a variable read before ``rclpy.init``.
    """
    from fpm_guard.ros import client
    global _server
    env = env or client.ros_environment()
    if (os.environ.get('FPM_GUARD_TEST_FORK', '1') == '0'
            or module != 'fpm_guard.ros'
            or set(kwargs) - {'stdout', 'stderr'}):
        return client.start_node(ros_args, env=env, module=module, **kwargs)
    if _server is None or _server.proc.poll() is not None:
        _server = _Server(env)
    if {k for k in set(env) | set(_server.env)
            if env.get(k) != _server.env.get(k)} - _IGNORED:
        return client.start_node(ros_args, env=env, module=module, **kwargs)
    import fpm_guard.ros
    main = os.path.join(os.path.dirname(fpm_guard.ros.__file__),
                        '__main__.py')
    args = [main] + (['--ros-args', *ros_args] if ros_args else [])
    return ForkedNode(_server, args, env, kwargs.get('stdout', subprocess.PIPE),
                      kwargs.get('stderr', subprocess.PIPE))


# -- the server ---------------------------------------------------------------

def _child(start, sel, fds, request):
    """In the fork: become the node's process; returns its exit status."""
    for key in list(sel.get_map().values()):
        if isinstance(key.fileobj, socket.socket):
            key.fileobj.close()
        elif key.fd > 2:
            os.close(key.fd)            # a sibling's pidfd
        if isinstance(key.data, tuple):
            key.data[1].close()         # a sibling's connection
    sel.close()
    for target, fd in enumerate(fds):
        os.dup2(fd, target)
    for fd in set(fds) - {0, 1, 2}:
        os.close(fd)
    os.chdir(request['cwd'])
    os.environ.clear()
    os.environ.update(request['env'])
    sys.argv = request['argv']
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    return start.main()


def _serve(path):
    """Serve fork requests at ``path`` until stdin closes (returns None)."""
    from fpm_guard.ros import start
    import fpm_guard.ros.node  # noqa: F401 - numpy, rclpy, messages, core
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    listener.bind(path)
    listener.listen(64)
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ, 'request')
    sel.register(0, selectors.EVENT_READ, 'stdin')
    sys.stdout.buffer.write(b'ready\n')
    sys.stdout.flush()
    while True:
        for key, _ in sel.select():
            if key.data == 'stdin':
                if not os.read(0, 4096):
                    return None
            elif key.data == 'request':
                conn, _ = listener.accept()
                msg, fds, _, _ = socket.recv_fds(conn, 1 << 20, 3)
                request = json.loads(msg)
                sel.register(conn, selectors.EVENT_READ, 'connection')
                pid = os.fork()
                if pid == 0:
                    return _child(start, sel, fds, request)
                for fd in fds:
                    os.close(fd)
                sel.unregister(conn)
                conn.send(str(pid).encode())
                pidfd = os.pidfd_open(pid)
                sel.register(pidfd, selectors.EVENT_READ, (pid, conn))
            else:
                pid, conn = key.data
                sel.unregister(key.fd)
                os.close(key.fd)
                _, status = os.waitpid(pid, 0)
                try:
                    conn.send(str(status).encode())
                except OSError:
                    pass            # the test process let its handle go
                conn.close()


if __name__ == '__main__':
    sys.exit(_serve(sys.argv[1]))
