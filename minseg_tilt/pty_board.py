"""
A stand-in serial device: a pseudo-terminal the simulated MinSeg writes to.

A reader (the driver, pyserial) opens ``PtyBoard.path`` (or the ``link`` symlink) as it would
open /dev/ttyACM0. The board keeps a slave descriptor of its own so the device persists
while no reader is attached; writes never block: what does not fit in the pty buffer is
dropped, as a UART with nobody listening drops it.
"""

import os
import threading
import tty


class PtyBoard:
    """A pseudo-terminal serial port that can be unplugged and replugged."""

    def __init__(self, link: str | None = None) -> None:
        """Open a new pseudo-terminal; with ``link``, point a symlink of that name to it."""
        self.link = link or None
        self.path = ''
        self._lock = threading.Lock()
        self._master: int | None = None
        self._slave: int | None = None
        self.replug()

    @property
    def plugged(self) -> bool:
        """Return True while the pseudo-terminal is open."""
        return self._master is not None

    def write(self, data: bytes) -> int:
        """Write ``data`` without blocking; return the bytes written (the rest is dropped)."""
        with self._lock:
            if self._master is None:
                return 0
            view = memoryview(data)
            written = 0
            while written < len(view):
                try:
                    written += os.write(self._master, view[written:])
                except BlockingIOError:
                    break
            return written

    def read(self, max_bytes: int = 4096) -> bytes:
        """Return what the host wrote to the port so far (up to max_bytes), b'' if none."""
        with self._lock:
            if self._master is None:
                return b''
            try:
                return os.read(self._master, max_bytes)
            except (BlockingIOError, OSError):
                return b''

    def unplug(self) -> None:
        """Close the pseudo-terminal (a reader gets an error or end of file); remove our link."""
        with self._lock:
            self._close_fds()
            if self._link_is_ours():
                os.unlink(self.link)

    def replug(self) -> None:
        """Open a new pseudo-terminal (closing any open one) and re-point the link to it."""
        with self._lock:
            self._close_fds()
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            self._master, self._slave = master, slave
            self.path = os.ttyname(slave)
            if self.link is not None:
                self._point_link()

    def _point_link(self) -> None:
        """
        Point the link at the open pseudo-terminal, atomically (a reader never sees none).

        Raise ValueError naming the link when it cannot be made (a missing folder, a
        directory in its place); the pseudo-terminal is closed and nothing is left behind.
        """
        temporary = f'{self.link}.{os.getpid()}.tmp'
        try:
            if os.path.lexists(temporary):
                os.unlink(temporary)
            os.symlink(self.path, temporary)
            try:
                os.replace(temporary, self.link)
            except OSError:
                os.unlink(temporary)
                raise
        except OSError as error:
            self._close_fds()
            raise ValueError(f'link {self.link}: {error.strerror}') from error

    def close(self) -> None:
        """Unplug for good; calling it again does nothing."""
        self.unplug()

    def _link_is_ours(self) -> bool:
        return (self.link is not None and os.path.islink(self.link)
                and os.readlink(self.link) == self.path)

    def _close_fds(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None

    def __enter__(self) -> 'PtyBoard':
        """Return the open board."""
        return self

    def __exit__(self, *exc_info) -> None:
        """Close the board."""
        self.close()
