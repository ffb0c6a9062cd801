"""A script's ``main`` called in the test's own process, for tests of what a script writes and
prints rather than of its process: no interpreter start-up, no imports paid again. Each
script keeps tests that run it as a real process (exit code, one line, no traceback)."""

import importlib.util
import types
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parents[1] / 'scripts'


def load(name):
    """scripts/``name``.py as a module (imported, ``main`` not called)."""
    path = SCRIPTS / f'{name}.py'
    spec = importlib.util.spec_from_file_location(f'{name}_script', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def call(module, args, capture):
    """``module.main(args)``, its output read from ``capture`` (pytest's capfd or capsys);
    returns what subprocess.run would (returncode, stdout, stderr). An exit through
    SystemExit (argparse's usage errors) gives its code, as the process would."""
    capture.readouterr()
    try:
        code = module.main([str(arg) for arg in args])
    except SystemExit as stop:
        code = stop.code
    printed = capture.readouterr()
    return types.SimpleNamespace(returncode=code, stdout=printed.out, stderr=printed.err)
