"""The project's exception types: every user mistake raises one of these with a message
that names the problem and how to fix it."""


class HarpyError(Exception):
    """Base class of every error harpy raises on purpose."""


class ParameterError(HarpyError, ValueError):
    """A parameter is non-physical (non-positive mass or length, negative friction, ...)."""


class ModelError(HarpyError):
    """A URDF is missing, malformed, or lacks the joints and frames the model needs."""


class UnknownNameError(HarpyError, KeyError):
    """A foot, frame, coordinate or joint name that the model does not have."""

    def __str__(self) -> str:
        # KeyError quotes its argument; a readable sentence is more useful here.
        return str(self.args[0]) if self.args else ""


class InputError(HarpyError, ValueError):
    """A state or input array of the wrong size, or containing NaN or inf."""


class OutputError(HarpyError):
    """An output that the machine stopped taking while it was written: a full disk, a
    quota, a file system gone read-only. What was written so far is kept."""


class SolverError(HarpyError):
    """A numerical solve (KKT system, QP, NLP) failed."""


def read_user_file(path, what: str, error: type[HarpyError], missing_hint: str = "") -> str:
    """The text of the file ``path`` the user named as ``what`` (e.g. "gait file"), or an
    ``error`` saying why it cannot be read: missing, a directory, not text, not readable."""
    from pathlib import Path

    try:
        return Path(path).read_text()
    except FileNotFoundError:
        raise error(f"{what} {path} does not exist{missing_hint}") from None
    except IsADirectoryError:
        raise error(f"{what} {path} is a directory; give the path of a file") from None
    except UnicodeDecodeError:
        raise error(f"{what} {path} is not text (not UTF-8)") from None
    except OSError as failure:
        raise error(f"cannot read {what} {path}: {failure.strerror}") from None


def unknown_name(kind: str, name: object, valid: list[str] | tuple[str, ...]) -> UnknownNameError:
    """The error for a name that is not one of ``valid``, listing the valid ones."""
    plural = {"foot": "feet", "axis": "axes"}.get(kind, f"{kind}s")
    return UnknownNameError(f"unknown {kind} {name!r}; valid {plural}: {', '.join(valid)}")
