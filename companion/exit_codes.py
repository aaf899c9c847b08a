"""What `rotorloc`'s exit status means: the one table the CLI, the daemon and the unit share.

The systemd unit (companion/data/rotorloc-companion.service) restarts on failure except for
the codes that need a person (`NEEDS_A_PERSON`, its `RestartPreventExitStatus=`):

====  ============  ========================================================================
code  name          meaning
====  ============  ========================================================================
0     OK            finished, or stopped on request (SIGTERM/SIGINT): rotors at nominal
1     FAILED        a runtime failure: a daemon task died, parameters differ after `params`;
                    systemd restarts the companion
2     USAGE         bad command line, configuration, plan or input file: fix it, then start
3     ESTIMATOR     the estimator or its checkpoint cannot load: fix it, then start
4     UNAVAILABLE   a device or peer is not there (yet): serial port missing or busy, audio
                    device absent, UDP port in use, host name unresolved, no heartbeat in
                    time; systemd restarts (this is how the unit waits for a USB device)
130   INTERRUPTED   Ctrl-C in a foreground command
====  ============  ========================================================================
"""

from __future__ import annotations

import enum


class ExitCode(enum.IntEnum):
    OK = 0
    FAILED = 1
    USAGE = 2
    ESTIMATOR = 3
    UNAVAILABLE = 4
    INTERRUPTED = 130


NEEDS_A_PERSON = (ExitCode.USAGE, ExitCode.ESTIMATOR)
"""Exit statuses after which restarting cannot help (the unit's RestartPreventExitStatus)."""


class CliError(Exception):
    """A user-facing failure: `rotorloc` prints `rotorloc: error: <message>` (one line, no
    traceback) and exits with `code`."""

    def __init__(self, message: str, code: ExitCode = ExitCode.USAGE):
        super().__init__(message)
        self.code = code


class Unavailable(CliError):
    """A device or peer that is not there (yet): exit UNAVAILABLE, systemd restarts."""

    def __init__(self, message: str):
        super().__init__(message, ExitCode.UNAVAILABLE)
