"""User errors end in one line on stderr and exit code 2, never a traceback."""

from __future__ import annotations

import sys

import typer


class UserError(RuntimeError):
    """Something the user can fix: str() is the whole message."""


# The error types that are the user's to fix: classes, or "module:Class" names, which keep the CLI's
# start light (`hmpzoo --help` imports no subsystem). A name counts once its module is imported:
# an exception of a class whose module was never imported cannot have been raised.
_USER_ERRORS: list[type[BaseException] | str] = [
    UserError,
    "hmpzoo.specs.loader:SpecError",
    "hmpzoo.assets.wheels:AssetError",
    "hmpzoo.sim.base:SimError",
]


def register(*errors: type[BaseException] | str) -> None:
    """Let a subsystem declare its own user-facing error types (a class, or "module:Class" to import none)."""
    _USER_ERRORS.extend(errors)


def user_errors() -> tuple[type[BaseException], ...]:
    """The registered error types whose modules are loaded now."""
    found: list[type[BaseException]] = []
    for e in _USER_ERRORS:
        if isinstance(e, str):
            module, _, name = e.partition(":")
            e = getattr(sys.modules.get(module), name, None)
            if e is None:
                continue
        found.append(e)
    return tuple(found)


def run_guarded(app: typer.Typer, argv: list[str] | None = None) -> int:
    """Run the typer app; user errors print `error: ...` and give exit code 2."""
    try:
        app(args=argv, prog_name="hmpzoo", standalone_mode=False)
    except BaseException as e:
        if isinstance(e, user_errors()):
            print(f"error: {e}", file=sys.stderr)
            return 2
        if isinstance(e, typer.Exit):
            return e.exit_code
        if isinstance(e, typer.Abort):
            print("aborted", file=sys.stderr)
            return 130
        if isinstance(e, typer.TyperException):  # usage errors (an extra argument, an unknown option): one line too
            ctx = getattr(e, "ctx", None)
            hint = f" (see {ctx.command_path} --help)" if ctx is not None else ""
            print(f"error: {e.format_message()}{hint}", file=sys.stderr)
            return 2
        raise
    return 0
