"""Where the scope serves: loopback by default, and whether an address and port can be had."""

import ipaddress
import socket

DEFAULT_HOST = '127.0.0.1'
DEFAULT_PORT = 8080


def is_loopback(host: str) -> bool:
    """Return whether ``host`` is a loopback address (or ``localhost``)."""
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def port_problem(host: str, port: int) -> str | None:
    """Return why the page cannot be served on host:port (in use, no such address), or None."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as error:
        return f'cannot resolve {host}: {error.strerror}'
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(address)
        except OSError as error:
            return f'cannot serve on {host}:{port}: {error.strerror}'
    return None
