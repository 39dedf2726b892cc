"""CasADi functions evaluated on numpy arrays at the cost of the arithmetic alone.

Calling a ``casadi.Function`` from Python converts every argument and result to a ``DM``:
about 40 us a call, ten times the evaluation of Harpy's single-support terms. A ``Kernel``
evaluates the function on preallocated buffers instead (``Function.buffer``), in one of two
ways that give the same numbers to the last bit:

- CasADi's virtual machine: no compiler needed;
- the C that CasADi generates for it, compiled once per machine with the C compiler found
  (``$CC``, else ``cc`` on the PATH) and cached under ``$XDG_CACHE_HOME/harpy/kernels``
  (default ``~/.cache``): about six times faster. Floating-point contraction is off, so the
  compiled code rounds every operation as the virtual machine does.

``HARPY_KERNELS=vm`` keeps the virtual machine even where a compiler exists.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

COMPILE_FLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")


def compiler() -> str | None:
    """The C compiler kernels are compiled with, or None (``HARPY_KERNELS=vm``, or none)."""
    if os.environ.get("HARPY_KERNELS", "") == "vm":
        return None
    return shutil.which(os.environ.get("CC", "cc"))


def cache_folder() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root) / "harpy" / "kernels"


def compiled(function: ca.Function) -> ca.Function | None:
    """``function`` compiled to a shared library (made once, then loaded from the cache);
    None where there is no compiler (``compiler()``), and with a warning where compiling
    fails."""
    cc = compiler()
    if cc is None:
        return None
    name = function.name()
    key = hashlib.sha256(f"{function.serialize()}{COMPILE_FLAGS}".encode()).hexdigest()[:20]
    library = cache_folder() / f"{name}_{key}.so"
    try:
        if not library.exists():
            library.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=library.parent) as work:
                generator = ca.CodeGenerator(f"{name}.c")
                generator.add(function)
                generator.generate(f"{work}/")
                built = Path(work) / library.name
                subprocess.run([cc, *COMPILE_FLAGS, f"{work}/{name}.c", "-o", str(built)],
                               check=True, capture_output=True, text=True)
                # Atomic: parallel walks (a campaign's workers) may compile the same kernel.
                os.replace(built, library)
        return ca.external(name, str(library))
    except (OSError, subprocess.CalledProcessError, RuntimeError) as failure:
        detail = getattr(failure, "stderr", "") or failure
        warnings.warn(f"harpy: could not compile the {name} kernel with {cc} ({detail});"
                      " using CasADi's virtual machine (same numbers, slower). Set"
                      " HARPY_KERNELS=vm to skip compiling.", RuntimeWarning, stacklevel=3)
        return None


class Kernel:
    """``kernel(*inputs)`` returns the outputs of ``ca.Function(name, inputs, outputs)``,
    fresh on every call: a ``float`` for a 1 x 1 output, a vector for a column, a 2-D array
    otherwise. ``compile``: None compiles where a compiler exists (``compiler()``)."""

    def __init__(self, name: str, inputs: Sequence[ca.SX], outputs: Sequence[ca.SX],
                 input_names: Sequence[str], output_names: Sequence[str],
                 compile: bool | None = None):
        dense = [ca.densify(output) for output in outputs]
        # One flat result, copied once a call; the outputs are views of that copy.
        flat = ca.vertcat(*(ca.vec(output) for output in dense))
        if compile and compiler() is None:
            raise RuntimeError("no C compiler found (set CC, or unset HARPY_KERNELS=vm)")
        library = None if compile is False else compiled(
            ca.Function(name, list(inputs), [flat], list(input_names), ["flat"]))
        if library is None:
            # The kinematics each term recomputes, evaluated once (the C compiler does this
            # itself). Merging equal subexpressions leaves every result as it was.
            flat = ca.cse(flat)
        self.compiled = library is not None
        self.function = function = library or ca.Function(
            name, list(inputs), [flat], list(input_names), ["flat"])
        self.input_names, self.output_names = tuple(input_names), tuple(output_names)
        self._inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._result = np.zeros(function.nnz_out(0))
        self._buffer, self._evaluate = function.buffer()
        for i, array in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(array))
        self._buffer.set_res(0, memoryview(self._result))
        # How each output is read off the flat result: an index, a slice, or a slice and
        # the shape of a matrix (stored column by column, as CasADi does).
        self._layout: list[tuple[int | slice, tuple[int, int] | None]] = []
        start = 0
        for output in dense:
            rows, columns = output.shape
            size = rows * columns
            self._layout.append((start, None) if size == 1 else
                                (slice(start, start + size), None if columns == 1
                                 else (rows, columns)))
            start += size

    def named(self, *inputs) -> dict[str, Any]:
        """The outputs by name."""
        return dict(zip(self.output_names, self(*inputs), strict=True))

    def __call__(self, *inputs) -> tuple:
        for buffer, value in zip(self._inputs, inputs, strict=True):
            buffer[:] = value
        self._evaluate()
        result = self._result.copy()
        return tuple(result[where] if shape is None else
                     result[where].reshape(shape, order="F") for where, shape in self._layout)
