"""SSH keys of a virtual router: its host key, a client key pair with ``authorized_keys``, and ``known_hosts``.

Both SSH servers (:mod:`wiros.sim.sshd`, :mod:`wiros.sim.ssh_server`) and the demo's launcher use them; keys are made
once per directory and persist across restarts (a reboot), so clients keep verifying the same host key.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class KeyFiles:
    """The key files of one router's SSH directory."""

    host_key: Path
    host_key_pub: Path
    client_key: Path
    client_key_pub: Path
    authorized_keys: Path
    known_hosts: Path


def _keygen(path: Path, comment: str) -> None:
    if path.exists():
        return
    if shutil.which("ssh-keygen"):
        subprocess.run(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-C", comment, "-f", str(path)], check=True,
                       stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=20)
    else:                                   # paramiko cannot create ed25519 keys
        import paramiko
        key = paramiko.RSAKey.generate(2048)
        key.write_private_key_file(str(path))
        path.with_name(path.name + ".pub").write_text(f"{key.get_name()} {key.get_base64()} {comment}\n")
    os.chmod(path, 0o600)


def ensure_keys(directory: Path) -> KeyFiles:
    """Create (once) the host key, the client key and ``authorized_keys`` in ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    host, client = directory / "ssh_host_key", directory / "client_key"
    _keygen(host, "wiros-virtual-router-host")
    _keygen(client, "wiros-virtual-router-client")
    auth = directory / "authorized_keys"
    if not auth.exists():
        auth.write_text((directory / "client_key.pub").read_text())
        os.chmod(auth, 0o600)
    return KeyFiles(host, directory / "ssh_host_key.pub", client, directory / "client_key.pub", auth,
                    directory / "known_hosts")


def known_hosts_line(address: str, port: int, host_key_pub: Path) -> str:
    """The known_hosts entry of a host key (``[addr]:port`` unless the port is 22)."""
    kind, blob = host_key_pub.read_text().split()[:2]
    name = address if port == 22 else f"[{address}]:{port}"
    return f"{name} {kind} {blob}\n"

