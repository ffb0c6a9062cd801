"""What the command-line tools share: one-line usage errors and the command as it was run."""

import argparse
import os
import shlex
import sys

__all__ = ['UsageError', 'ArgumentParser', 'command_line']


class UsageError(Exception):
    """A bad argument: the tool prints one line and exits with 2."""


class ArgumentParser(argparse.ArgumentParser):
    """An argparse parser whose errors raise :class:`UsageError` instead of exiting, so the
    tool prints them in its own one-line form."""

    def error(self, message):
        raise UsageError(message)


def command_line(argv):
    """The exact command (interpreter, script, ``argv``), shell-quoted."""
    return shlex.join([os.path.relpath(sys.executable), sys.argv[0], *argv])
