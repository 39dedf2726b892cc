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
  virtual machine while a compile job of its own (``kernel_cache``) compiles it, within
  ``$HARPY_COMPILE_TIMEOUT`` seconds (inside ``compiles_held``, the job starts as the block
  ends); the job finishes the cache entry by itself, so a process that ends does not wait for it.
  A cached library is loaded only where its record (its size, SHA-256 and layout) matches
  it; any other entry is compiled anew.

``HARPY_KERNELS=vm`` keeps the virtual machine even where a compiler exists.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future
from operator import itemgetter
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np

from harpy.dynamics import kernel_cache
from harpy.errors import InputError

COMPILE_FLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")
# Derivatives are long straight-line code: -O1 runs it as fast as -O2 and compiles it seven
# times faster (a second derivative of 55k operations: 5 s instead of 37 s).
DERIVATIVE_FLAGS = ("-O1", *COMPILE_FLAGS[1:])
# Seconds a compile may take unless HARPY_COMPILE_TIMEOUT says otherwise: over a hundred
# times the slowest one (the gait design's second derivatives, 5 s; a DS step kernel, 2 s),
# room for a machine busy with other work; a compiler that takes longer is stuck.
COMPILE_TIMEOUT = 600.0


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


def compile_timeout() -> float:
    """The seconds a kernel's compile may take: ``$HARPY_COMPILE_TIMEOUT``, else
    ``COMPILE_TIMEOUT``. A compiler still running then is killed, and the kernel stays on
    the virtual machine."""
    text = os.environ.get("HARPY_COMPILE_TIMEOUT", "")
    if not text:
        return COMPILE_TIMEOUT
    try:
        limit = float(text)
    except ValueError:
        limit = math.nan
    if not (math.isfinite(limit) and limit > 0.0):
        raise InputError(f"HARPY_COMPILE_TIMEOUT={text!r}: give the seconds a kernel compile"
                         f" may take (above 0), or leave it unset ({COMPILE_TIMEOUT:g} s)")
    return limit


def check_settings() -> None:
    """InputError unless HARPY_KERNELS and HARPY_COMPILE_TIMEOUT are valid (every command
    checks them before any work)."""
    compiler()
    compile_timeout()


def cache_folder() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root) / "harpy" / "kernels"


@functools.cache
def _builders() -> str:
    """A hash of the code that builds kernels (harpy.dynamics, harpy.control and the SS
    rollout): changing any of it makes every cached kernel anew."""
    package = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256(f"casadi {ca.__version__} {COMPILE_FLAGS}".encode())
    for path in sorted([*package.glob("dynamics/*.py"), *package.glob("control/*.py"),
                        package / "sim" / "rollout.py"]):
        digest.update(path.read_bytes())
    return digest.hexdigest()


class Layout(NamedTuple):
    """What a kernel's function computes: inputs of these names, and one flat result that
    holds outputs of these shapes and names, matrices row by row."""

    shapes: tuple[tuple[int, int], ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]

    @classmethod
    def of(cls, shapes: Sequence[Sequence[int]], input_names: Sequence[str],
           output_names: Sequence[str]) -> Layout:
        """ValueError or TypeError where ``shapes`` are not pairs of whole numbers."""
        pairs = []
        for shape in shapes:
            rows, columns = shape
            if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0
                       for n in (rows, columns)):
                raise ValueError(f"a shape of {shape!r}")
            pairs.append((rows, columns))
        return cls(tuple(pairs), tuple(input_names), tuple(output_names))

    def as_dict(self) -> dict:
        return {"shapes": [list(shape) for shape in self.shapes],
                "input_names": list(self.input_names), "output_names": list(self.output_names)}

    def fits(self, function: ca.Function) -> bool:
        """Whether ``function`` computes this layout: its inputs so named, and one output
        of the outputs' total size."""
        return (function.name_in() == list(self.input_names) and function.n_out() == 1
                and len(self.shapes) == len(self.output_names)
                and sum(rows * columns for rows, columns in self.shapes) == function.nnz_out(0))


class _Built(NamedTuple):
    """What a compile job gave: ``library`` written, or why not."""

    library: Path | None
    failure: str | None


def _library(function: ca.Function, flags: Sequence[str], derivatives: bool) -> Path:
    """A library of ``cache_folder()`` named by a hash of the function and its flags."""
    key = hashlib.sha256(f"{function.serialize()}{tuple(flags)}{derivatives}".encode())
    return cache_folder() / f"{function.name()}_{key.hexdigest()[:20]}.so"


def _source(function: ca.Function, derivatives: bool) -> str:
    """The C of ``function``. ``derivatives``: also its Jacobian, its reverse-mode
    derivative and that one's Jacobian, which CasADi finds in the library by their names:
    the Jacobian and Hessian of an NLP made of the loaded function evaluate compiled code
    too (multiplying seeds by these Jacobians, the way CasADi does for a function without
    forward mode)."""
    generator = ca.CodeGenerator(f"{function.name()}.c")
    generator.add(function)
    if derivatives:
        reverse = function.reverse(1)
        for member in (function.jacobian(), reverse, reverse.jacobian()):
            generator.add(member)
    return generator.dump()


def _write_job(name: str, source: str, cc: list[str], flags: Sequence[str], library: Path,
               layout: dict | None) -> dict:
    """The compile job (``kernel_cache.main``) of the ``name`` kernel's C ``source``, written
    into a work folder of the cache that the job will own."""
    folder = cache_folder()
    folder.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=folder, prefix=".compile-"))
    try:
        c_file = work / f"{name}.c"
        c_file.write_text(source)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return {"source": str(c_file), "command": [*cc, *flags], "library": str(library),
            "layout": layout, "time_limit": compile_timeout(), "slots": _cores()}


def _start_job(job: dict) -> subprocess.Popen:
    """The compile ``job`` running in a session of its own: Ctrl-C in the terminal stops the
    walk, not the compile, which finishes its cache entry whether or not this process is
    still there."""
    try:
        return subprocess.Popen([sys.executable, "-I", kernel_cache.__file__, json.dumps(job)],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, start_new_session=True)
    except BaseException:
        shutil.rmtree(Path(job["source"]).parent, ignore_errors=True)
        raise


def _build(name: str, cc: list[str], library: Path, job: subprocess.Popen) -> _Built:
    """What the compile ``job`` of the ``name`` kernel gave, once it has ended."""
    _, error = job.communicate()
    if job.returncode == 0:
        return _Built(library, None)
    detail = error.decode(errors="replace").strip() or f"exit status {job.returncode}"
    return _Built(library, f"could not compile the {name} kernel with {' '.join(cc)}"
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
    ``derivatives``: see ``_source``."""
    cc = compiler()
    if cc is None:
        return [None] * len(functions)
    flags = DERIVATIVE_FLAGS if derivatives else COMPILE_FLAGS
    libraries = [_library(function, flags, derivatives) for function in functions]
    loaded = [_loaded(function.name(), library, None)
              for function, library in zip(functions, libraries, strict=True)]
    pending = {k: _compile(function, cc, flags, derivatives, libraries[k], None)
               for k, function in enumerate(functions) if loaded[k] is None}
    for k, future in pending.items():
        loaded[k] = _adopted(functions[k].name(), future, None, stacklevel=2)
    return loaded


def compiled(function: ca.Function, derivatives: bool = False) -> ca.Function | None:
    """``compiled_all`` of one function."""
    return compiled_all([function], derivatives)[0]


def make_kernel(name: str, symbols: Callable[[], KernelSymbols], content: str | None = None,
                compile: bool = True) -> Kernel:
    """The kernel of ``symbols()``, compiled where a compiler exists unless ``compile`` is
    False. ``content`` describes everything the symbols depend on but harpy's code (the
    model, the gait, ...): a compiled kernel of the same content and code is then loaded
    from the cache without building the symbols. A cache entry that does not match its
    record is made anew.

    A kernel not in the cache is compiled in the background (``_compile``): until its
    library is ready it evaluates on CasADi's virtual machine, with the same numbers, so a
    script's first run on a machine overlaps its compiles with each other and with its work
    (``harpy walk`` holds them to its end, ``compiles_held``). ``Kernel.wait`` waits for it."""
    cc = compiler() if compile else None
    library = None
    if cc is not None and content is not None:
        key = hashlib.sha256(f"{name} {content} {_builders()}".encode()).hexdigest()[:20]
        library = cache_folder() / f"{name}_{key}.so"
        loaded = _load(name, library)
        if loaded is not None:
            return loaded
    inputs, outputs, input_names, output_names = symbols()
    dense = [ca.densify(output) for output in outputs]
    layout = Layout.of([output.shape for output in dense], input_names, output_names)
    # One flat result, copied once a call; the outputs are views of that copy, matrices
    # row by row (numpy's order, so that a view of one is a plain reshape). The kinematics
    # each term recomputes are merged into one evaluation (ca.cse), in the function that is
    # both compiled and interpreted: the two then round every operation alike.
    flat = ca.cse(ca.vertcat(*(ca.vec(output.T) for output in dense)))
    function = ca.Function(name, list(inputs), [flat], list(input_names), ["flat"])
    if cc is None:
        return Kernel(function, *layout)
    if library is None:
        library = _library(function, COMPILE_FLAGS, False)
    return Kernel(function, *layout, pending=_compile(function, cc, COMPILE_FLAGS, False,
                                                      library, layout.as_dict()))


# Compiles started and not yet ended, by library: a second robot of the same model waits
# for the first one's (and does not start another into the same file).
_in_progress: dict[Path, Future] = {}


# The starts of the compile jobs held back (``compiles_held``), or None: none are.
_held: list[Callable[[], None]] | None = None


@contextlib.contextmanager
def compiles_held() -> Iterator[None]:
    """The compile jobs asked for inside start as the block ends, however it ends: for a
    short command whose outputs should not wait behind compiles that only its next run will
    use (its kernels evaluate on the virtual machine meanwhile). Waiting for a compile
    inside starts every job held, and holds no more. A block inside another is part of it.
    """
    global _held
    if _held is not None:
        yield
        return
    _held = []
    try:
        yield
    finally:
        _start_held()


def _start_held() -> None:
    """Start every held job, each one even past a Ctrl-C at another (raised after): a job
    left unstarted would leave its kernel's waits waiting for ever."""
    global _held
    starts, _held = _held or [], None
    interrupted = None
    for start in starts:
        try:
            start()
        except BaseException as error:
            interrupted = interrupted or error
    if interrupted is not None:
        raise interrupted


def wait_for_compiles() -> None:
    """Wait for every compile this process has started, held ones included (for a script
    that wants them in the cache before it goes on: nothing waits for them at exit)."""
    _start_held()
    for future in list(_in_progress.values()):
        future.exception()


def _forget_compiles() -> None:
    """In a forked child: the compiles, and those held, are the parent's."""
    global _held
    _in_progress.clear()
    _held = None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_compiles)


def _compile(function: ca.Function, cc: list[str], flags: Sequence[str], derivatives: bool,
             library: Path, layout: dict | None) -> Future:
    """The future ``_Built`` of ``function``'s compile to ``library``, recorded with
    ``layout``: the C is generated in the calling thread and its job started there (or
    where ``compiles_held`` ends), and the job waited for in a daemon thread, which touches
    no CasADi object and which nothing waits for at exit."""
    running = _in_progress.get(library)
    if running is not None and not running.done():
        return running
    name = function.name()
    future: Future = Future()
    # Generated now, in the thread that owns the function; written as the job starts, so
    # that a process killed while it holds its compiles leaves nothing in the cache.
    source = _source(function, derivatives)

    def start() -> None:
        # Whatever stops it (a cache folder that cannot be written, say), the future says
        # so: the kernel then stays on the virtual machine instead of waiting for it.
        try:
            process = _start_job(_write_job(name, source, cc, flags, library, layout))
            threading.Thread(target=wait_for_job, args=(process,),
                             name=f"harpy-compile-{name}", daemon=True).start()
        except BaseException as error:
            future.set_result(_Built(library, f"could not start the compile of the {name}"
                                              f" kernel ({error})"))
            if not isinstance(error, Exception):
                raise

    def wait_for_job(process: subprocess.Popen) -> None:
        try:
            future.set_result(_build(name, cc, library, process))
        except Exception as error:  # a bug: the kernel warns and stays on the virtual machine
            future.set_exception(error)

    if _held is None:
        start()
    else:
        _held.append(start)
    _in_progress[library] = future
    return future


def _load_library(name: str, library: Path) -> tuple[ca.Function, dict | None] | None:
    """The function of a cached ``library`` and its recorded layout, or None where the
    library does not match its record (missing, damaged, cut short by a killed compile)
    or does not load (made on another machine; its record is then dropped, so that it is
    compiled anew)."""
    record = kernel_cache.read_record(library)
    if record is None:
        return None
    try:
        return ca.external(name, str(library)), record["layout"]
    except RuntimeError:
        kernel_cache.record_path(library).unlink(missing_ok=True)
        return None


def _loaded(name: str, library: Path, layout: dict | None) -> ca.Function | None:
    """The function of ``library`` where it is recorded with ``layout`` and fits it."""
    found = _load_library(name, library)
    if found is None or found[1] != layout:
        return None
    function = found[0]
    return function if layout is None or Layout.of(**layout).fits(function) else None


def _load(name: str, library: Path) -> Kernel | None:
    """The cached kernel, or None where it is missing, does not match its record, or its
    layout is not its function's."""
    found = _load_library(name, library)
    if found is None:
        return None
    function, saved = found
    try:
        layout = Layout.of(**saved)
    except (TypeError, ValueError):
        return None
    return Kernel(function, *layout) if layout.fits(function) else None


def _adopted(name: str, pending: Future, layout: dict | None, stacklevel: int
             ) -> ca.Function | None:
    """The function ``pending`` compiled, loaded from its library (waits for it); None,
    with a warning, where the compile failed."""
    if not pending.done():  # held, perhaps: waiting for it starts it
        _start_held()
    try:
        built = pending.result()
    except Exception as error:  # whatever failed, the virtual machine gives the same numbers
        built = _Built(None, f"compiling the {name} kernel failed: {error!r}")
    failure = built.failure
    if failure is None:
        function = _loaded(name, built.library, layout)
        if function is not None:
            return function
        failure = f"the {name} kernel's library {built.library} does not match its record"
    _warn(failure, stacklevel + 1)
    return None


def _picker(places: list) -> Callable[[Sequence], tuple]:
    """A function of a sequence that returns a tuple of its items at ``places`` (one C call;
    ``itemgetter`` of one place would return the item itself)."""
    if len(places) > 1:
        return itemgetter(*places)
    return lambda items: tuple(items[place] for place in places)


class Kernel:
    """``kernel(*inputs)`` returns the outputs of a function of one flat output holding
    outputs of ``shapes`` (``make_kernel`` makes them), fresh on every call: a ``float`` for
    a 1 x 1 output, a vector for a column, a 2-D array otherwise. Not thread-safe: an
    evaluation writes the kernel's buffers.

    ``pending``: the compile on its way (a future ``_Built``); the kernel evaluates
    ``function`` until it has ended, and for good where it failed or runs in a forked child
    of the process that started it."""

    def __init__(self, function: ca.Function, shapes: Sequence[tuple[int, int]],
                 input_names: Sequence[str], output_names: Sequence[str],
                 pending: Future | None = None):
        self.input_names, self.output_names = tuple(input_names), tuple(output_names)
        self._shapes = tuple(shapes)
        self._inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._held: list[np.ndarray | None] = [None] * len(self._inputs)  # in the buffers
        # A float for a one-number input is written as an item: a quarter of the cost of
        # a slice assignment, which takes numpy's general path.
        self._single = tuple(array.size == 1 for array in self._inputs)
        self._result = np.zeros(function.nnz_out(0))
        self._bind(function)
        self._pending, self._owner = pending, os.getpid()
        if not shapes:
            raise InputError(f"the {function.name()} kernel has no outputs: give it at least one")
        # Where each output lies in the flat result: the scalars' indices, and views of the
        # result shaped as the other outputs (matrices stored row by row).
        scalars: list[tuple[int, int]] = []
        arrays: list[tuple[int, np.ndarray]] = []
        start = 0
        for k, (rows, columns) in enumerate(shapes):
            size = rows * columns
            if size == 1:
                scalars.append((k, start))
            else:
                view = self._result[start:start + size]
                arrays.append((k, view.reshape(rows, columns) if columns > 1 else view))
            start += size
        # A call takes the scalars out together as Python floats and copies each array out
        # of its view (in C, by map), then puts the outputs back in their order.
        scalar_places = np.array([place for _, place in scalars], dtype=int)
        views = tuple(view for _, view in arrays)
        position = {k: j for j, (k, _) in enumerate(scalars + arrays)}
        order = _picker([position[k] for k in range(len(shapes))])
        result, copy = self._result, np.ndarray.copy
        if not arrays:
            self._pick = lambda: tuple(result[scalar_places].tolist())
        elif not scalars:
            self._pick = lambda: tuple(map(copy, views))
        else:
            self._pick = lambda: order(tuple(result[scalar_places].tolist())
                                       + tuple(map(copy, views)))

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
        if os.getpid() != self._owner:  # a forked child: the compile is the parent's
            return
        layout = Layout.of(self._shapes, self.input_names, self.output_names)
        function = _adopted(self.function.name(), pending, layout.as_dict(), stacklevel=3)
        if function is not None:
            self._bind(function)

    def __call__(self, *inputs) -> tuple:
        if self._pending is not None and self._pending.done():
            self._adopt()
        held = self._held
        if len(inputs) != len(held):
            raise InputError(f"the {self.function.name()} kernel takes {len(held)} inputs"
                             f" ({', '.join(self.input_names)}), not {len(inputs)}")
        buffers, single = self._inputs, self._single
        for k, value in enumerate(inputs):
            # A read-only array that owns its data and is in its buffer already (the body's
            # parameters, the gait's values) is not copied again: it cannot have changed.
            if value is held[k]:
                continue
            if single[k] and type(value) is float:
                buffers[k][0] = value
                held[k] = None
                continue
            buffers[k][...] = value
            held[k] = value if (type(value) is np.ndarray and value.base is None
                                and not value.flags.writeable) else None
        self._evaluate()
        return self._pick()
