"""``cluster keys new``: one random 32-byte key per robot for the brick's UDP link.

Each key is written to ``DIR/<robot_id>.key`` (64 hex digits, mode 0600 so only its owner
reads it). The same file goes to the robot (``--key-file``) and to the gateway (which reads
the whole folder); anyone holding it can speak for that robot, so it is a secret.
"""

import os
import secrets

from protocol.errors import ConfigError
from protocol.keys import validate_id
from protocol.udp_frames import KEY_BYTES, format_key


def new_keys(robot_ids, out_dir, force=False):
    """Write a fresh key for every id in ``robot_ids`` into ``out_dir``; return the paths.

    Existing key files are kept unless ``force`` (a new key breaks the robot's running link);
    an invalid or repeated id raises ConfigError before anything is written.
    """
    ids = list(robot_ids)
    if not ids:
        raise ConfigError("name at least one robot id")
    for rid in ids:
        try:
            validate_id(rid)
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
    if len(set(ids)) != len(ids):
        raise ConfigError("robot ids must be unique")
    paths = [os.path.join(out_dir, rid + ".key") for rid in ids]
    existing = [p for p in paths if os.path.exists(p)]
    if existing and not force:
        raise ConfigError(
            "key file(s) exist: %s (use --force to replace them)" % ", ".join(existing)
        )
    os.makedirs(out_dir, mode=0o700, exist_ok=True)
    for path in paths:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as handle:
            handle.write(format_key(secrets.token_bytes(KEY_BYTES)))
        os.chmod(path, 0o600)  # also when the file existed with other permissions
    return paths
