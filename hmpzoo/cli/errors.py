"""User errors end in one line on stderr and exit code 2, never a traceback."""

from __future__ import annotations

import sys

import typer

from hmpzoo.assets.wheels import AssetError
from hmpzoo.specs.loader import SpecError


class UserError(RuntimeError):
    """Something the user can fix: str() is the whole message."""


USER_ERRORS: tuple[type[BaseException], ...] = (UserError, SpecError, AssetError)


def register(*errors: type[BaseException]) -> None:
    """Let a subsystem declare its own user-facing error types."""
    global USER_ERRORS
    USER_ERRORS = (*USER_ERRORS, *errors)


def run_guarded(app: typer.Typer, argv: list[str] | None = None) -> int:
    """Run the typer app; user errors print `error: ...` and give exit code 2."""
    try:
        app(args=argv, prog_name="hmpzoo", standalone_mode=False)
    except USER_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except typer.Exit as e:
        return e.exit_code
    except typer.Abort:
        print("aborted", file=sys.stderr)
        return 130
    except Exception as e:  # click usage errors
        import click

        if isinstance(e, click.ClickException):
            e.show()
            return 2
        raise
    return 0
