"""The scenario a launcher hands its children, pinned by a digest.

``swarm run`` writes ``scenario.toml`` into the run directory and tells each child the
BLAKE2b digest of that text in its environment (``SCENARIO_DIGEST_ENV``); a child reads
the file once and runs it only if its bytes have that digest. A file replaced between the
launcher's write and a child's read (by anyone who could write into the directory) is
refused in one line (exit 2), never run. A child started by hand or by a deployment has no
digest and reads its ``--scenario`` as given.
"""

from __future__ import annotations

import hashlib
import hmac
import os
from pathlib import Path

from rangeswarm.spec.scenario import Scenario, ScenarioError, load, loads_bytes

SCENARIO_DIGEST_ENV = "RANGESWARM_SCENARIO_DIGEST"


def digest(data: bytes) -> str:
    return hashlib.blake2b(data, digest_size=32).hexdigest()


def digest_env(scenario_toml: str) -> dict[str, str]:
    """The children's environment entry pinning the scenario text the launcher wrote."""
    return {SCENARIO_DIGEST_ENV: digest(scenario_toml.encode("utf-8"))}


def load_pinned(path: str | Path, import_policy: bool = False) -> Scenario:
    """``scenario.load(path)``, refused (ScenarioError) unless the file's bytes have the
    digest in the environment, when there is one. The bytes checked are the bytes parsed."""
    want = os.environ.get(SCENARIO_DIGEST_ENV)
    if not want:
        return load(path, import_policy)
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    if not hmac.compare_digest(digest(data), want):
        raise ScenarioError(f"{path}: not the scenario the launcher wrote (its digest "
                            "differs): refused")
    return loads_bytes(data, path, import_policy)
