"""A raw pseudo-terminal whose slave end a driver opens with pyserial, like a USB serial device.

The twin owns the master end: a reader thread hands received bytes to a
callback, and write() (thread-safe) sends bytes to the driver. Reader and writer
need separate threads on a PTY: a blocked write must not stop reading.
close() closes the master, so the driver sees the device disappear (EIO).
"""

import errno
import logging
import os
import select
import threading
import time
import tty

log = logging.getLogger(__name__)


class PtyLink:
    def __init__(self, on_data, name="pty", write_timeout_s=1.0):
        """on_data(bytes) is called from the reader thread for every chunk received."""
        self.name = name
        self._on_data = on_data
        self._write_timeout_s = write_timeout_s
        self._master, self._slave = os.openpty()
        # termios lives on the slave: raw mode, no echo, no line editing, no CR/LF mapping
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self._wake_r, self._wake_w = os.pipe()
        self._write_lock = threading.Lock()
        self._closed = False
        self.bytes_in = 0
        self.bytes_out = 0
        self.dropped_bytes = 0  # writes the driver did not read within write_timeout_s
        self._reader = threading.Thread(target=self._read_loop, name=name + "-reader", daemon=True)
        self._reader.start()

    @property
    def closed(self):
        return self._closed

    def write(self, data):
        """Send bytes to the driver; returns False if dropped (closed, or not read in time)."""
        data = memoryview(bytes(data))
        with self._write_lock:
            deadline = time.monotonic() + self._write_timeout_s
            while len(data):
                if self._closed:
                    self.dropped_bytes += len(data)
                    return False
                try:
                    n = os.write(self._master, data)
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
                    select.select([], [self._master], [], min(left, 0.05))
                except (OSError, ValueError):
                    pass
        return True

    def close(self):
        """Stop the reader and close the master: the driver's next read/write fails."""
        if self._closed:
            return
        self._closed = True
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        if threading.current_thread() is not self._reader:
            self._reader.join(timeout=2.0)
        with self._write_lock:
            for fd in (self._master, self._slave, self._wake_r, self._wake_w):
                try:
                    os.close(fd)
                except OSError:
                    pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _read_loop(self):
        while not self._closed:
            try:
                ready, _, _ = select.select([self._master, self._wake_r], [], [], 0.5)
            except (OSError, ValueError):
                break
            if self._closed:
                break
            if self._master not in ready:
                continue
            try:
                data = os.read(self._master, 4096)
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
