"""The ``bci-brake`` command line (typer).

Each sub-module registers its commands on :data:`app`; they import heavy libraries inside the command body so
``bci-brake --help`` stays fast. User mistakes (:class:`~bci_brake.validation.BciBrakeError`) print one line
``error: ...`` and exit with status 2; no traceback.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys

import typer

from ..validation import BciBrakeError

app = typer.Typer(
    name="bci-brake",
    help="EEG brake-intention detection.",  # the command list is appended once every command is registered
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Commands appear in --help in this order; modules found later are appended.
_ORDER = ("simulate", "train", "evaluate", "label", "align", "serve", "replay", "live", "models")


#: Entry-point group of commands that live outside this package (``serve`` lives with the service in ``api``).
PLUGIN_GROUP = "bci_brake.commands"


def _order_key(name: str) -> tuple[int, str]:
    """Commands in the order of :data:`_ORDER`, others after them by name."""
    return (_ORDER.index(name) if name in _ORDER else len(_ORDER), name)


def _register_commands() -> None:
    from importlib.metadata import entry_points

    found = {m.name: None for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_")}
    found.update({ep.name: ep for ep in entry_points(group=PLUGIN_GROUP)})
    for name in sorted(found, key=_order_key):
        if found[name] is None:
            importlib.import_module(f"{__name__}.{name}")
            continue
        try:
            found[name].load()(app)
        except Exception as exc:  # one broken plugin must not take every other command with it
            print(f"warning: command {name!r} ({found[name].value}) could not be loaded: {exc}", file=sys.stderr)
    # the top-level help names the commands that exist (plugins included), not a list kept by hand
    names = [c.name or c.callback.__name__.replace("_", "-") for c in app.registered_commands]
    names += [g.name for g in app.registered_groups]
    names.sort(key=_order_key)
    listed = ", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else "".join(names)
    app.info.help = f"EEG brake-intention detection: {listed}."


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print ``error: message`` to stderr and return the :class:`typer.Exit` to raise."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


def as_option_error(exc: BciBrakeError, params) -> BciBrakeError:
    """`exc` with the parameter its message names first (``timeout_s: expected ...``), when it is one of `params`,
    spelt as the command's option (``--timeout-s: expected ...``): for a command that hands its options, named as
    the parameters, to a Python class whose checks name its parameters. Other errors as they are."""
    field, sep, rest = str(exc).partition(": ")
    if not sep or field not in set(params):
        return exc
    try:
        return type(exc)(f"--{field.replace('_', '-')}: {rest}")
    except TypeError:  # an error class that takes more than its message
        return exc


def warn_ignored_n_jobs(n_jobs: int | None, scheduler: str | None) -> None:
    """Warn on stderr that ``--n-jobs`` is ignored beside a ``--scheduler`` (its workers run the tasks).

    The scheduler is parsed either way, so a typo in it fails before any data are read.
    """
    from ..parallel import parse_scheduler

    try:
        kind = parse_scheduler(scheduler)[0]
    except BciBrakeError as exc:
        raise as_option_error(exc, ("scheduler",)) from None
    if kind != "joblib" and n_jobs is not None:
        typer.echo("warning: --n-jobs: not used with --scheduler, ignored", err=True)


def _interrupt(signum, frame) -> None:
    """SIGINT (and SIGTERM) as Python's default SIGINT handler, remembered: typer turns the KeyboardInterrupt of a
    running command into a silent status 130, and :func:`main` says what happened. SIGTERM (a supervisor,
    ``timeout``) unwinds the same way, so worker pools and temporary files are cleaned up as after Ctrl-C."""
    _INTERRUPTED.append(signum)
    raise KeyboardInterrupt


_INTERRUPTED: list[int] = []


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: runs :data:`app`, turning user errors into one line and exit status 2."""
    import signal
    import threading

    main_thread = threading.current_thread() is threading.main_thread()
    ours = main_thread and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    # also where SIGINT is ignored (a background job of a non-interactive shell), which a supervisor still stops
    terminate = main_thread and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    if ours or terminate:
        _INTERRUPTED.clear()
    if ours:
        signal.signal(signal.SIGINT, _interrupt)
    if terminate:
        signal.signal(signal.SIGTERM, _interrupt)
    try:
        # without standalone mode click returns the status of `raise typer.Exit(code)` instead of exiting
        status = app(args=argv, standalone_mode=False)
        if _INTERRUPTED:
            raise KeyboardInterrupt
        if isinstance(status, int) and status:
            sys.exit(status)
    except BciBrakeError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as exc:
        typer.echo(f"error: {exc.strerror or exc}: {exc.filename}", err=True)
        sys.exit(2)
    except OSError as exc:  # disk full, read-only file system
        typer.echo(f"error: {exc.strerror or exc}" + (f": {exc.filename}" if exc.filename else ""), err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        terminated = _INTERRUPTED[:1] == [signal.SIGTERM]
        typer.echo("terminated" if terminated else "interrupted", err=True)
        sys.exit(128 + signal.SIGTERM if terminated else 130)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        sys.exit(1)
    except Exception as exc:  # usage errors arrive as click exceptions in non-standalone mode
        if isinstance(exc, _click_exceptions()):
            ctx = getattr(exc, "ctx", None)
            hint = f" (see {ctx.command_path} --help)" if ctx is not None else ""
            message = " ".join(exc.format_message().split())
            if not message:  # no command given: click printed the help and says nothing itself
                message = "expected a command, got none"
            typer.echo(f"error: {message}{hint}", err=True)
            sys.exit(exc.exit_code)
        raise
    finally:
        if ours:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        if terminate:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _click_exceptions() -> tuple[type, ...]:
    """Click's usage-error classes: typer may ship its own copy of click beside the standalone package."""
    classes = []
    try:
        from typer._click.exceptions import ClickException as vendored

        classes.append(vendored)
    except ImportError:
        pass
    import click

    classes.append(click.exceptions.ClickException)
    return tuple(classes)


# last: command modules import `app` and `fail` from this module
_register_commands()


if __name__ == "__main__":  # pragma: no cover
    main()
