"""What Prefect may print while a command runs a flow: nothing, unless ``autolabel --verbose``.

A command that runs a flow in this process starts Prefect's temporary server and logs every
flow and task state, and a failed run logs its traceback before the command prints its one-line
error. Offline, the server's telemetry also fails ("Failed to send telemetry"), and on a busy
2-core machine the server takes longer to start than Prefect's 20 s wait. So each command runs
with Prefect's analytics off, a 120 s start-up wait and, without --verbose, Prefect's console
output at CRITICAL; variables the user set are left as they are. They take effect where
Prefect is first imported by the command (the console script); the environment is restored after.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

OFFLINE = {"PREFECT_SERVER_ANALYTICS_ENABLED": "false", "DO_NOT_TRACK": "1"}
# Two training jobs on the two cores took the temporary server past 20 s (measured: a CLI command's
# "Timed out while attempting to connect to ephemeral Prefect API server").
STARTUP = {"PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "120"}
# Prefect's console handlers (its loggers' and the root logger's, in this process and in its
# temporary server's) print only CRITICAL; the loggers keep their levels, so a Prefect server
# still receives the run logs. SQLAlchemy sets its own logger to WARNING, so logger levels alone
# would still let the server's shutdown errors through.
QUIET = {"PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL": "CRITICAL", "PREFECT_LOGGING_HANDLERS_DEBUG_LEVEL": "CRITICAL"}


@contextmanager
def prefect_output(verbose: bool) -> Iterator[None]:
    """Run the body with Prefect offline and, unless ``verbose``, quiet (see the module docstring)."""
    wanted = OFFLINE | STARTUP | ({} if verbose else QUIET)
    added = {name: value for name, value in wanted.items() if name not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)
