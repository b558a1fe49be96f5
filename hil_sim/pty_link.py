"""A raw pseudo-terminal whose slave end a driver opens with pyserial, like a USB serial device.

The twin owns the master end: a reader thread hands received bytes to a
callback, and write() (thread-safe) sends bytes to the driver. Reader and writer
need separate threads on a PTY: a blocked write must not stop reading.

``port`` is a stable path, like the udev symlink /dev/serial/by-id/... of a real
USB serial device: a symlink in a private temp folder pointing at the current
/dev/pts/N. unplug() closes the master (the driver sees the device disappear:
EIO / hangup) and removes the symlink, so reopening fails as it would with the
cable out; replug() makes a new pty and re-points the symlink, so a driver that
reopens ``port`` finds the device again. close() unplugs for good.
"""

import errno
import logging
import os
import select
import shutil
import tempfile
import threading
import time
import tty

log = logging.getLogger(__name__)


class _Plug:
    """The fds and reader thread of one pty; a replug makes a new one."""

    def __init__(self, link):
        self.master, self.slave = os.openpty()
        # termios lives on the slave: raw mode, no echo, no line editing, no CR/LF mapping
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.tty_path = os.ttyname(self.slave)
        self.wake_r, self.wake_w = os.pipe()
        self.stopped = False
        self.reader = threading.Thread(target=link._read_loop, args=(self,), name=link.name + "-reader",
                                       daemon=True)

    def stop(self, write_lock):
        self.stopped = True
        try:
            os.write(self.wake_w, b"x")
        except OSError:
            pass
        if threading.current_thread() is not self.reader:
            self.reader.join(timeout=2.0)
        with write_lock:
            for fd in (self.master, self.slave, self.wake_r, self.wake_w):
                try:
                    os.close(fd)
                except OSError:
                    pass


class PtyLink:
    def __init__(self, on_data, name="pty", write_timeout_s=1.0):
        """on_data(bytes) is called from the reader thread for every chunk received."""
        self.name = name
        self._on_data = on_data
        self._write_timeout_s = write_timeout_s
        self._dir = tempfile.mkdtemp(prefix="phenorig-%s-" % name)
        self.port = os.path.join(self._dir, name)  # stable across unplug/replug
        self._write_lock = threading.Lock()
        self._plug_lock = threading.Lock()
        self._closed = False
        self._plug = None
        self.bytes_in = 0
        self.bytes_out = 0
        self.dropped_bytes = 0  # writes the driver did not read within write_timeout_s, or while unplugged
        self.replugs = 0
        self._plug_in()

    @property
    def closed(self):
        return self._closed

    @property
    def plugged(self):
        return self._plug is not None

    @property
    def tty_path(self):
        """The current /dev/pts/N behind ``port`` (None while unplugged)."""
        plug = self._plug
        return plug.tty_path if plug else None

    def unplug(self):
        """Pull the cable: close the master (the driver's reads/writes fail) and remove the symlink."""
        with self._plug_lock:
            plug, self._plug = self._plug, None
            try:
                os.unlink(self.port)
            except FileNotFoundError:
                pass
        if plug is not None:
            plug.stop(self._write_lock)

    def replug(self):
        """Plug the cable back in: a new pty, the symlink re-pointed at it."""
        if self._closed:
            raise RuntimeError("%s: closed, cannot replug" % self.name)
        self.unplug()
        self._plug_in()
        self.replugs += 1

    def _plug_in(self):
        with self._plug_lock:
            plug = _Plug(self)
            tmp = self.port + ".new"
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            os.symlink(plug.tty_path, tmp)
            os.replace(tmp, self.port)  # atomic, like udev re-pointing the by-id link
            self._plug = plug
            plug.reader.start()

    def write(self, data):
        """Send bytes to the driver; returns False if dropped (unplugged, closed, or not read in time)."""
        data = memoryview(bytes(data))
        with self._write_lock:
            plug = self._plug
            deadline = time.monotonic() + self._write_timeout_s
            while len(data):
                if self._closed or plug is None or plug.stopped:
                    self.dropped_bytes += len(data)
                    return False
                try:
                    n = os.write(plug.master, data)
                    self.bytes_out += n
                    data = data[n:]
                    continue
                except BlockingIOError:
                    pass
                except OSError:
                    self.dropped_bytes += len(data)
                    return False
                left = deadline - time.monotonic()
                if left <= 0:
                    self.dropped_bytes += len(data)
                    log.warning("%s: driver not reading, dropped %d bytes", self.name, len(data))
                    return False
                try:
                    select.select([], [plug.master], [], min(left, 0.05))
                except (OSError, ValueError):
                    pass
        return True

    def close(self):
        """Unplug for good and remove the temp folder."""
        if self._closed:
            return
        self._closed = True
        self.unplug()
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _read_loop(self, plug):
        while not plug.stopped:
            try:
                ready, _, _ = select.select([plug.master, plug.wake_r], [], [], 0.5)
            except (OSError, ValueError):
                break
            if plug.stopped:
                break
            if plug.master not in ready:
                continue
            try:
                data = os.read(plug.master, 4096)
            except BlockingIOError:
                continue
            except OSError as e:
                if e.errno == errno.EIO:  # no slave open right now; keep serving
                    time.sleep(0.01)
                    continue
                break
            if not data:
                continue
            self.bytes_in += len(data)
            try:
                self._on_data(data)
            except Exception:
                log.exception("%s: on_data callback failed", self.name)


class PtyTwin:
    """What every serial twin shares: its stable port path behind a PtyLink in self._link."""

    _link: PtyLink

    @property
    def port(self):
        """Stable device path (a symlink to the current pty), the same after replug()."""
        return self._link.port

    @property
    def plugged(self):
        return self._link.plugged

    def close(self):  # each twin stops its own threads
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
