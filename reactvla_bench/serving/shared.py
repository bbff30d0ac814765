"""``run --workers W --shared-policy``: the policy loaded once, for every worker.

The run's own process builds the policy behind a batching ``PolicyServer`` on loopback (a
port the OS picks, a token made for this run), on ``--device``; the W env workers play with
``remote`` clients of it, so their ``infer`` requests share forward passes (``--max-batch``
W; a learned policy's passes padded to W rows, so the rows do not depend on which requests
met). Rows are those of the policy itself (its name, checkpoint and settings), so such a run
resumes, and is resumed by, a run of the policy in-process, and adds the serving columns.
"""

from __future__ import annotations

import secrets
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from ..config import RunConfig
from ..policies.base import traits_of
from .server import PolicyServer


@dataclass(frozen=True)
class SharedPolicy:
    """Where the workers find the run's policy."""

    url: str
    token: str


@contextmanager
def shared_policy(config: RunConfig) -> Iterator[SharedPolicy]:
    """The run's policy served to its workers for as long as the block runs; SetupError
    (from building it) before any worker starts."""
    from ..build import policy_from  # build imports the harness, which this module serves

    token = secrets.token_hex(16)
    built: list = []

    def build():
        policy = policy_from(config.policy, config.checkpoint, config.policy_kwargs,
                             config.device)
        built.append(policy)
        return policy

    server = PolicyServer(build, config.policy, host="127.0.0.1", port=0, token=token,
                          max_clients=config.workers, max_batch=config.workers,
                          max_wait_ms=config.batch_wait_ms, log=lambda line: None)
    thread = threading.Thread(target=server.serve_forever, name="shared-policy", daemon=True)
    thread.start()
    try:
        yield SharedPolicy(server.url, token)
    finally:
        server.shutdown()
        thread.join(timeout=30)
        for policy in built:
            close = traits_of(policy).close
            if close is not None:
                close()
