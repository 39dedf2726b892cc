"""CasADi functions evaluated on numpy arrays at the cost of the arithmetic alone.

Calling a ``casadi.Function`` from Python converts every argument and result to a ``DM``:
about 40 us a call, ten times the evaluation of Harpy's single-support terms. A ``Kernel``
evaluates the function on preallocated buffers instead (``Function.buffer``), in one of two
ways that give the same numbers to the last bit:

- CasADi's virtual machine: no compiler needed;
- the C that CasADi generates for it, compiled once per machine with the C compiler found
  (``$CC``, else ``cc`` on the PATH) and cached under ``$XDG_CACHE_HOME/harpy/kernels``
  (default ``~/.cache``): about six times faster. Floating-point contraction is off, so the
  compiled code rounds every operation as the virtual machine does. A kernel runs on the
  virtual machine while it is being compiled, in a thread of its own.

``HARPY_KERNELS=vm`` keeps the virtual machine even where a compiler exists.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shlex
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from operator import itemgetter
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np

from harpy.errors import InputError

COMPILE_FLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")
# Derivatives are long straight-line code: -O1 runs it as fast as -O2 and compiles it seven
# times faster (a second derivative of 55k operations: 5 s instead of 37 s).
DERIVATIVE_FLAGS = ("-O1", *COMPILE_FLAGS[1:])


class KernelSymbols(NamedTuple):
    """What a kernel evaluates: CasADi symbols of its inputs and expressions of its outputs."""

    inputs: Sequence[ca.SX]
    outputs: Sequence[ca.SX]
    input_names: Sequence[str]
    output_names: Sequence[str]


def compiler() -> list[str] | None:
    """The command of the C compiler kernels are compiled with (``$CC``, e.g. ``ccache
    gcc``, else ``cc``), or None: ``HARPY_KERNELS=vm``, or no compiler found."""
    choice = os.environ.get("HARPY_KERNELS", "")
    if choice not in ("", "vm"):
        raise InputError(f"HARPY_KERNELS={choice!r}: set it to vm (CasADi's virtual machine,"
                         " no compiler) or leave it unset (compiled where a compiler exists)")
    command = shlex.split(os.environ.get("CC", "cc"))
    if choice == "vm" or not command or shutil.which(command[0]) is None:
        return None
    return command


def cache_folder() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root) / "harpy" / "kernels"


@functools.cache
def _builders() -> str:
    """A hash of the code that builds kernels (harpy.dynamics and harpy.control): changing
    any of it makes every cached kernel anew."""
    package = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256(f"casadi {ca.__version__} {COMPILE_FLAGS}".encode())
    for path in sorted([*package.glob("dynamics/*.py"), *package.glob("control/*.py")]):
        digest.update(path.read_bytes())
    return digest.hexdigest()


class _Built(NamedTuple):
    """What a compile gave: the function loaded from its library, or None and why not."""

    function: ca.Function | None
    failure: str | None


def _library(function: ca.Function, flags: Sequence[str], derivatives: bool) -> Path:
    """A library of ``cache_folder()`` named by a hash of the function and its flags."""
    key = hashlib.sha256(f"{function.serialize()}{tuple(flags)}{derivatives}".encode())
    return cache_folder() / f"{function.name()}_{key.hexdigest()[:20]}.so"


def _build(function: ca.Function, cc: list[str], library: Path, derivatives: bool = False,
           reuse: bool = True) -> _Built:
    """``function`` compiled by ``cc`` to ``library`` (kept where it exists and ``reuse``)
    and loaded from it.

    ``derivatives``: the library also holds the function's Jacobian, its reverse-mode
    derivative and that one's Jacobian, which CasADi finds by their names: the Jacobian and
    Hessian of an NLP made of the loaded function evaluate compiled code too (multiplying
    seeds by these Jacobians, the way CasADi does for a function without forward mode)."""
    name = function.name()
    flags = DERIVATIVE_FLAGS if derivatives else COMPILE_FLAGS
    try:
        if not (reuse and library.exists()):
            library.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=library.parent) as work:
                generator = ca.CodeGenerator(f"{name}.c")
                generator.add(function)
                if derivatives:
                    reverse = function.reverse(1)
                    for member in (function.jacobian(), reverse, reverse.jacobian()):
                        generator.add(member)
                generator.generate(f"{work}/")
                built = Path(work) / library.name
                subprocess.run([*cc, *flags, f"{work}/{name}.c", "-o", str(built)],
                               check=True, capture_output=True, text=True)
                # Atomic: parallel walks (a campaign's workers) may compile the same kernel,
                # and a process that has loaded the old file keeps it.
                os.replace(built, library)
        return _Built(ca.external(name, str(library)), None)
    except (OSError, subprocess.CalledProcessError, RuntimeError) as failure:
        detail = getattr(failure, "stderr", "") or failure
        return _Built(None, f"could not compile the {name} kernel with {' '.join(cc)}"
                            f" ({detail})")


def _warn(failure: str, stacklevel: int) -> None:
    warnings.warn(f"harpy: {failure}; using CasADi's virtual machine (same numbers, slower)."
                  " Set HARPY_KERNELS=vm to skip compiling.", RuntimeWarning,
                  stacklevel=stacklevel + 1)


def _cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
        os.cpu_count() or 1)


def compiled_all(functions: Sequence[ca.Function], derivatives: bool = False
                 ) -> list[ca.Function | None]:
    """Each function compiled to a library of ``cache_folder()`` named by its hash (made
    once, then loaded), the C compilers running side by side, one per core; None for each
    where there is no compiler (``compiler()``), and with a warning where compiling fails.
    ``derivatives``: see ``_build``."""
    cc = compiler()
    if cc is None:
        return [None] * len(functions)
    flags = DERIVATIVE_FLAGS if derivatives else COMPILE_FLAGS
    with ThreadPoolExecutor(max_workers=max(1, min(len(functions), _cores()))) as pool:
        built = list(pool.map(
            lambda function: _build(function, cc, _library(function, flags, derivatives),
                                    derivatives), functions))
    for outcome in built:
        if outcome.failure is not None:
            _warn(outcome.failure, stacklevel=2)
    return [outcome.function for outcome in built]


def compiled(function: ca.Function, derivatives: bool = False) -> ca.Function | None:
    """``compiled_all`` of one function."""
    return compiled_all([function], derivatives)[0]


def make_kernel(name: str, symbols: Callable[[], KernelSymbols], content: str | None = None,
                compile: bool = True) -> Kernel:
    """The kernel of ``symbols()``, compiled where a compiler exists unless ``compile`` is
    False. ``content`` describes everything the symbols depend on but harpy's code (the
    model, the gait, ...): a compiled kernel of the same content and code is then loaded
    from the cache without building the symbols. A cache entry that cannot be read is made
    anew.

    A kernel not in the cache is compiled in the background (``_compile``): until its
    library is ready it evaluates on CasADi's virtual machine, with the same numbers, so a
    walk's first run on a machine overlaps its compiles with each other and with the walk.
    ``Kernel.wait`` waits for it."""
    cc = compiler() if compile else None
    library = layout = None
    if cc is not None and content is not None:
        key = hashlib.sha256(f"{name} {content} {_builders()}".encode()).hexdigest()[:20]
        library = cache_folder() / f"{name}_{key}.so"
        layout = library.with_suffix(".json")
        loaded = _load(name, library, layout)
        if loaded is not None:
            return loaded
    inputs, outputs, input_names, output_names = symbols()
    dense = [ca.densify(output) for output in outputs]
    shapes = [output.shape for output in dense]
    # One flat result, copied once a call; the outputs are views of that copy, matrices
    # row by row (numpy's order, so that a view of one is a plain reshape). The kinematics
    # each term recomputes are merged into one evaluation (ca.cse), in the function that is
    # both compiled and interpreted: the two then round every operation alike.
    flat = ca.cse(ca.vertcat(*(ca.vec(output.T) for output in dense)))
    function = ca.Function(name, list(inputs), [flat], list(input_names), ["flat"])
    if cc is None:
        return Kernel(function, shapes, input_names, output_names)
    if library is None:
        library = _library(function, COMPILE_FLAGS, False)
    names = {"shapes": shapes, "input_names": list(input_names),
             "output_names": list(output_names)}
    return Kernel(function, shapes, input_names, output_names,
                  pending=_compile(function, cc, library, layout, names))


# Compiles submitted and not yet ended, by library: a second robot of the same model waits
# for the first one's (and does not start another into the same file).
_in_progress: dict[Path, Future] = {}


@functools.cache
def _compilers() -> ThreadPoolExecutor:
    """The threads kernels are compiled in, one per core. Python waits at exit for every
    compile submitted: each ends in the cache (an interrupted first walk on a machine exits
    when its compilers are done)."""
    return ThreadPoolExecutor(max_workers=_cores(), thread_name_prefix="harpy-kernel-compiler")


def wait_for_compiles() -> None:
    """Wait for every compile this process has submitted (before a fork, e.g.: a thread
    that holds a lock at the fork leaves it held in the child for ever)."""
    for future in list(_in_progress.values()):
        future.exception()


def _forget_compiles() -> None:
    """In a forked child: the compile threads stayed in the parent."""
    _compilers.cache_clear()
    _in_progress.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_compiles)


def _compile(function: ca.Function, cc: list[str], library: Path, layout: Path | None,
             names: dict) -> Future:
    """The future ``_Built`` of ``function``'s compile to ``library`` (and its ``layout``,
    which lets the next process load it without building it), in a compile thread. The
    thread works on a copy of the function: no CasADi object is shared between threads."""
    running = _in_progress.get(library)
    if running is not None and not running.done():
        return running
    copy = ca.Function.deserialize(function.serialize())

    def job() -> _Built:
        built = _build(copy, cc, library, reuse=False)
        if built.function is not None and layout is not None:
            _save_layout(layout, names)
        return built

    _in_progress[library] = future = _compilers().submit(job)
    return future


def _load(name: str, library: Path, layout: Path) -> Kernel | None:
    """The cached kernel, or None where it is missing or cannot be read (written on another
    machine, damaged, or half-written by a process that was killed)."""
    if not (library.exists() and layout.exists()):
        return None
    try:
        saved = json.loads(layout.read_text())
        return Kernel(ca.external(name, str(library)),
                      [tuple(shape) for shape in saved["shapes"]], saved["input_names"],
                      saved["output_names"])
    except (OSError, RuntimeError, ValueError, KeyError, TypeError):
        return None


def _save_layout(layout: Path, values: dict) -> None:
    """Written whole and renamed, as the library: a parallel walk may be reading it. A cache
    that cannot be written costs the next walk a compile, nothing else."""
    try:
        with tempfile.NamedTemporaryFile("w", dir=layout.parent, suffix=".partial",
                                         delete=False) as partial:
            json.dump(values, partial)
        os.replace(partial.name, layout)
    except OSError:
        pass


class Kernel:
    """``kernel(*inputs)`` returns the outputs of a function of one flat output holding
    outputs of ``shapes`` (``make_kernel`` makes them), fresh on every call: a ``float`` for
    a 1 x 1 output, a vector for a column, a 2-D array otherwise. Not thread-safe: an
    evaluation writes the kernel's buffers.

    ``pending``: the compile on its way (a future ``_Built``); the kernel evaluates
    ``function`` until it has ended, and for good where it failed or runs in the parent of a
    forked process."""

    def __init__(self, function: ca.Function, shapes: Sequence[tuple[int, int]],
                 input_names: Sequence[str], output_names: Sequence[str],
                 pending: Future | None = None):
        self.input_names, self.output_names = tuple(input_names), tuple(output_names)
        self._inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._result = np.zeros(function.nnz_out(0))
        self._bind(function)
        self._pending, self._owner = pending, os.getpid()
        # Where each output lies in the flat result (an index for a scalar, else a slice),
        # and the matrices among them with their shapes (stored row by row).
        places: list[int | slice] = []
        self._matrices: list[tuple[int, tuple[int, int]]] = []
        start = 0
        for k, (rows, columns) in enumerate(shapes):
            size = rows * columns
            places.append(start if size == 1 else slice(start, start + size))
            if columns > 1:
                self._matrices.append((k, (rows, columns)))
            start += size
        if not places:
            raise InputError(f"the {function.name()} kernel has no outputs: give it at least one")
        # One C call slices them all (itemgetter of a single place would not give a tuple).
        self._slice = itemgetter(*places) if len(places) > 1 else lambda flat: (flat[places[0]],)

    @property
    def compiled(self) -> bool:
        """Evaluating compiled code (not CasADi's virtual machine)."""
        return self.function.class_name() == "External"

    def wait(self) -> Kernel:
        """This kernel once its compile has ended (compiled, or on the virtual machine where
        the compile failed)."""
        if self._pending is not None:
            self._adopt()
        return self

    def _bind(self, function: ca.Function) -> None:
        """Evaluate ``function`` on the kernel's input and result arrays."""
        self.function = function
        self._buffer, self._evaluate = function.buffer()
        for i, array in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(array))
        self._buffer.set_res(0, memoryview(self._result))

    def _adopt(self) -> None:
        """The pending compile's function in place of the virtual machine (waits for it);
        the virtual machine stays where the compile failed, with a warning."""
        pending, self._pending = self._pending, None
        if os.getpid() != self._owner:  # a forked child: the compile runs in the parent
            return
        try:
            built = pending.result()
        except Exception as error:  # whatever failed, the virtual machine gives the same numbers
            built = _Built(None, f"compiling the {self.function.name()} kernel failed:"
                                 f" {error!r}")
        if built.failure is not None:
            _warn(built.failure, stacklevel=3)
        if built.function is not None:
            self._bind(built.function)

    def __call__(self, *inputs) -> tuple:
        if self._pending is not None and self._pending.done():
            self._adopt()
        for buffer, value in zip(self._inputs, inputs, strict=True):
            buffer[:] = value
        self._evaluate()
        outputs = self._slice(self._result.copy())
        if not self._matrices:
            return outputs
        outputs = list(outputs)
        for k, shape in self._matrices:
            outputs[k] = outputs[k].reshape(shape)
        return tuple(outputs)
