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


def shared_server(config: RunConfig, host: str, token: str,
                  built: list | None = None) -> PolicyServer:
    """A batching server of the run's policy for its ``config.workers`` clients on ``host``
    (a port the OS picks); each policy it builds is added to ``built``. Here and on the Ray
    backend's server actor."""
    from ..build import policy_from  # build imports the harness, which this module serves

    def build():
        policy = policy_from(config.policy, config.checkpoint, config.policy_kwargs,
                             config.device)
        if built is not None:
            built.append(policy)
        return policy

    return PolicyServer(build, config.policy, host=host, port=0, token=token,
                        max_clients=config.workers, max_batch=config.workers,
                        max_wait_ms=config.batch_wait_ms, log=lambda line: None)


@contextmanager
def shared_policy(config: RunConfig) -> Iterator[SharedPolicy]:
    """The run's policy served to its workers for as long as the block runs; SetupError
    (from building it) before any worker starts."""
    token = secrets.token_hex(16)
    built: list = []
    server = shared_server(config, "127.0.0.1", token, built)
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
