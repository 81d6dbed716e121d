"""Joining a Ray cluster, or starting a local one, for the commands that spread work over Ray.

A local instance (no address) is bound to the loopback address, with no dashboard: it sends nothing to any other
address of the machine. So is the driver of a cluster at a loopback address (a head started with ``ray start --head
--node-ip-address 127.0.0.1`` and ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, Ray's switch to a node address on the
loopback). An address is checked before Ray is asked (Ray itself waits long on an address where no cluster listens).
A cluster with token authentication (Ray's default for the clusters it starts) is joined with the token Ray keeps
(``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH`` or ``~/.ray/auth_token``), as ``ray start --address`` joins one.
"""

from __future__ import annotations

import os
import pathlib
import socket
import sys
from typing import Any

#: the host names of the loopback interface
LOOPBACK = ("127.0.0.1", "localhost", "::1")


class RayClusterError(ValueError):
    """Ray cannot start: Ray missing, or an address that answers no Ray cluster."""


def check_address(address: str, flag: str = "--address", timeout: float = 5.0) -> None:
    """Refuse, before Ray is asked, an address that is not ``HOST:PORT`` (or ``ray://HOST:PORT``, Ray's client) or at
    which nothing listens; ``"auto"`` (the cluster ``ray start`` made on this machine) is left to Ray.

    :raises RayClusterError: saying what is wrong and how to start a cluster
    """
    if address == "auto":
        return
    host, port = _split(address)
    if not host or not port.isdigit():
        raise RayClusterError(
            f"{flag} {address!r} is not HOST:PORT (a head's GCS address, printed by `ray start --head`, e.g. "
            "10.0.0.5:6379), ray://HOST:PORT (Ray's client) or auto; leave it out to run on a local instance."
        )
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as error:
        raise RayClusterError(
            f"No Ray cluster answers at {address} ({error.strerror or error}): start its head there with `ray start "
            f"--head --port {port}` (and `ray start --address {host}:{port}` on the other nodes), check the address "
            f"`ray status` prints on the head, or leave out {flag} to run on a local instance."
        ) from None


def connect(address: str | None, flag: str = "--address") -> bool:
    """Join the Ray cluster at ``address``, or start a local instance bound to the loopback address.

    :return: whether this call started Ray (the caller shuts it down when done)
    :raises RayClusterError: where Ray is missing or the address answers no cluster
    """
    loopback = address is None or _split(address)[0] in LOOPBACK
    if loopback:  # Ray's own switch (read when ray is imported) for a node address on the loopback interface
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    ray = import_ray()
    if ray.is_initialized():
        return False
    if loopback:  # where ray was imported before the switch was set, its constant holds the old value
        constants: Any = sys.modules["ray._private.ray_constants"]
        constants.ENABLE_RAY_CLUSTER = False
    if address is not None:
        _offer_token()
    runtime_env = None  # the workers read and write the driver's datasets
    if "MINARI_DATASETS_PATH" in os.environ:
        root = str(pathlib.Path(os.environ["MINARI_DATASETS_PATH"]).absolute())
        runtime_env = {"env_vars": {"MINARI_DATASETS_PATH": root}}
    if address is None:
        ray.init(address="local", _node_ip_address="127.0.0.1", include_dashboard=False, runtime_env=runtime_env)
        return True
    check_address(address, flag)
    try:
        ray.init(address=address, runtime_env=runtime_env)
    except (ConnectionError, RuntimeError, TimeoutError) as error:
        raise RayClusterError(
            f"Ray could not join a cluster at {address} ({error}): give the address `ray status` prints on the head; "
            "a cluster with token authentication also needs its token, in RAY_AUTH_TOKEN or ~/.ray/auth_token."
        ) from None
    return True


def import_ray() -> Any:
    """Ray, or a :class:`RayClusterError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise RayClusterError("Spreading work over Ray needs Ray: pip install 'sb3_bcql[ray]'.") from None
    return ray


def _split(address: str) -> tuple[str, str]:
    """``(host, port)`` of ``HOST:PORT`` or ``ray://HOST:PORT`` (an IPv6 host's brackets taken off)."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    return host.strip("[]"), port


def _offer_token() -> None:
    """Join with the authentication token Ray keeps, where it keeps one (``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH``
    or ``~/.ray/auth_token``) and ``RAY_AUTH_MODE`` is not set: what ``ray start --address`` does, by Ray's own
    function where this Ray has it (Ray 2.60; the Rays before token authentication have none, and later ones find
    the token themselves)."""
    try:
        from ray._private.authentication import authentication_token_setup
    except ImportError:
        return
    enable = getattr(authentication_token_setup, "maybe_enable_token_auth_if_token_available", None)
    if enable is not None:
        enable(warn_if_disabled=False)
