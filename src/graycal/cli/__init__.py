"""The ``graycal`` command line (typer). Exit codes (README.md): 0 success, 2 bad input
or usage (one line on stderr naming the file and the problem), 3 finished but the self-check
failed (outputs written, one ``self-check failed:`` line per reason on stderr), 1 internal failure.

The commands live in ``cli/calibrate.py``, ``cli/simulate.py`` and ``cli/evaluate.py``;
this module maps graycal's typed errors to exit codes."""

from __future__ import annotations

import os
import sys

# OpenCV's and FFmpeg's own log lines would break the one-line error contract on stderr; set
# before anything imports cv2 (a user's own setting wins)
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

from graycal.cli import calibrate, cameras, evaluate, simulate  # noqa: E402,F401  (register the commands)
from graycal.cli.app import app  # noqa: E402
from graycal.errors import GraycalError, InputError, SelfCheckFailed  # noqa: E402


def _click_exception_types() -> tuple[tuple[type, ...], tuple[type, ...], tuple[type, ...]]:
    """``(ClickException, UsageError, Abort)`` classes of every click the installed typer may
    raise: typer >= 0.20 ships its own vendored copy (``typer._click``), older typers use the
    ``click`` package. Both are caught so a typo is a usage error (exit 2), never "internal"."""
    mods = []
    for name in ("typer._click.exceptions", "click.exceptions"):
        try:
            mods.append(__import__(name, fromlist=["ClickException"]))
        except ImportError:
            continue
    return (
        tuple(m.ClickException for m in mods),
        tuple(m.UsageError for m in mods),
        tuple(getattr(m, "Abort") for m in mods if hasattr(m, "Abort")),
    )


def usage_error_line(e: Exception) -> str:
    """One line for a usage error: the problem, then the command's usage and where help is."""
    ctx = getattr(e, "ctx", None)
    usage = ""
    if ctx is not None:
        try:
            usage = " ".join(ctx.get_usage().split())
        except Exception:  # noqa: BLE001 - the message without the usage is still the message
            usage = ""
        usage = f" ({usage}; --help for more)" if usage else ""
    return f"error: {e.format_message()}{usage}"


# The core names its own parameters in an InputError (CalibrateOptions fields, function
# arguments); on the command line they are these flags.
CLI_FLAGS = {
    "fixed": "--fix",
    "camera": "--camera",
    "camera_model": "--camera-model",
    "initial": "--initial",
    "knots_per_second": "--knots-per-second",
    "scheduler": "--scheduler",
    "calibration": "--calibration",
}


def input_error_line(e: InputError) -> str:
    """``error: SOURCE: PROBLEM`` with a core parameter name shown as its command-line flag."""
    source = CLI_FLAGS.get(e.source, e.source)
    return f"error: {e.problem}" if source is None else f"error: {source}: {e.problem}"


def main() -> None:
    """Entry point: maps graycal's typed errors to exit codes and one-line messages
    (2 bad input or usage, 3 self-check failed - raised by the command itself, 1 our bug)."""
    click_errors, usage_errors, aborts = _click_exception_types()
    import warnings

    if not os.environ.get("GRAYCAL_DEBUG"):
        warnings.filterwarnings(
            "ignore", category=RuntimeWarning
        )  # numpy's overflow/invalid notes on bad data: the checks say it in words
    try:
        app(standalone_mode=False)
    except InputError as e:
        print(input_error_line(e), file=sys.stderr)
        sys.exit(2)
    except SelfCheckFailed as e:
        for reason in e.reasons:
            print(f"self-check failed: {reason}", file=sys.stderr)
        sys.exit(3)
    except GraycalError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    except SystemExit:
        raise
    except usage_errors as e:
        if type(e).__name__ == "NoArgsIsHelpError":  # bare `graycal` / `graycal evaluate`: the help is the answer
            e.show()
            sys.exit(2)
        print(usage_error_line(e), file=sys.stderr)
        sys.exit(2)
    except click_errors as e:
        e.show()
        sys.exit(e.exit_code)
    except aborts:
        print("aborted", file=sys.stderr)
        sys.exit(1)
    except Exception as e:  # noqa: BLE001 - last line of defence for users
        if os.environ.get("GRAYCAL_DEBUG"):
            raise
        print(f"internal error: {type(e).__name__}: {e} (set GRAYCAL_DEBUG=1 for a traceback)", file=sys.stderr)
        sys.exit(1)
