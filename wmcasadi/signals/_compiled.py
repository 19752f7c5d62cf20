"""CasADi Functions compiled to C with the system compiler, cached on disk by content.

``compile_function(f)`` generates C code for ``f`` (``casadi.CodeGenerator``), compiles it
into a shared library with ``gcc`` (or ``$CC``) and loads it back with ``casadi.external``.
The library is kept in a cache directory under a SHA-256 of the generated source, the
compiler and its flags, so a second process (a Monte-Carlo worker) or a second session loads
it without compiling.  Without a C compiler, or when compilation fails, the Function stays
on CasADi's virtual machine and the returned :class:`Compiled` says so (``backend="vm"``
with the reason); the numbers are the same, since the code is compiled without
floating-point contraction (``-ffp-contract=off``): the VM and the C code do the same IEEE
operations in the same order (tests/test_fastpath.py checks bit equality).

Used by the watermark generator's fixed-step integration (:mod:`._generator`) and by the
simulation (the fast RK4 loop and the CVODES right-hand side).  :func:`compile_library`
compiles plain C source the same way, cached alike (the fast path's lane kernel, loaded
with ``ctypes``).
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "Compiled",
    "compile_function",
    "compile_library",
    "find_compiler",
    "cache_dir",
    "bind",
    "COMPILE_FLAGS",
]

#: Flags of every compilation: -O3 was 7 % faster than -O2 on the robot's RK4 loop,
#: -march=native no faster (and it would tie the cache to one CPU); no contraction of
#: a * b + c into fused multiply-adds, so that the C code rounds as CasADi's VM does.
COMPILE_FLAGS = ("-O3", "-fPIC", "-shared", "-ffp-contract=off")

#: Loaded libraries kept per process (a library is a few hundred kB).
_MAX_LOADED = 32

_lock = threading.Lock()
_loaded: OrderedDict[str, Compiled] = OrderedDict()


@dataclass(frozen=True)
class Compiled:
    """A Function and how it runs.

    Attributes
    ----------
    function : casadi.Function
        The compiled Function (``casadi.external``), or the original one on the VM.
    backend : {"c", "vm"}
        Compiled C code or CasADi's virtual machine.
    note : str
        The library's path, or why the Function stayed on the VM.
    """

    function: ca.Function
    backend: str
    note: str


def bind(buffer: Any, args: Sequence[Any], results: Sequence[Any] = ()) -> None:
    """Point a ``Function.buffer()`` at numpy memory: ``args`` and ``results`` are
    C-contiguous float64 arrays laid out as CasADi's column-major inputs and outputs (a
    ``(L, rows)`` C-order array is a ``(rows, L)`` column-major matrix).  The arrays must
    outlive the next evaluation; results are written in place."""
    for i, a in enumerate(args):
        buffer.set_arg(i, memoryview(_flat(a)))
    for i, a in enumerate(results):
        buffer.set_res(i, memoryview(_flat(a)))


def _flat(a: Any) -> Any:
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous):
        raise TypeError("buffers must be C-contiguous float64 numpy arrays")
    return a.reshape(-1)


def find_compiler() -> str | None:
    """The C compiler: ``$CC`` if set, else ``gcc``; None if it is not on the PATH."""
    return shutil.which(os.environ.get("CC") or "gcc")


def cache_dir() -> Path:
    """Directory of the compiled libraries: ``$WMCASADI_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/wmcasadi`` (``~/.cache/wmcasadi``); a temporary directory if that
    cannot be written."""
    env = os.environ.get("WMCASADI_CACHE_DIR")
    if env:
        base = Path(env)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = (Path(xdg) if xdg else Path.home() / ".cache") / "wmcasadi"
    for where in (base / "c", Path(tempfile.gettempdir()) / f"wmcasadi-{os.getuid()}" / "c"):
        try:
            where.mkdir(parents=True, exist_ok=True)
            if os.access(where, os.W_OK):
                return where
        except OSError:
            continue
    return Path(tempfile.mkdtemp(prefix="wmcasadi-c-"))


@lru_cache(maxsize=8)
def _compiler_id(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=60)
        first = out.stdout.splitlines()[0] if out.stdout else ""
    except (OSError, subprocess.SubprocessError):
        first = ""
    return f"{os.path.realpath(cc)}|{first}|{platform.machine()}"


def compile_function(
    f: ca.Function, *, extra: Sequence[ca.Function] = (), options: dict[str, Any] | None = None
) -> Compiled:
    """``f`` compiled to C and loaded (with the ``extra`` Functions in the same library,
    e.g. ``f.jacobian()`` so that CasADi finds the derivative of an external Function, and
    ``options`` for ``casadi.external``), or ``f`` itself on the VM when no compiler is found
    or compilation fails.

    The result is memoised per process by the generated source; the library is cached on
    disk (:func:`cache_dir`), written atomically, so concurrent processes are safe.
    """
    cc = find_compiler()
    if cc is None:
        return Compiled(f, "vm", _no_compiler())
    gen = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
    gen.add(f)
    for g in extra:
        gen.add(g)
    source = gen.dump()
    key = _source_key(source, cc)
    memo = f"{key}|{sorted((options or {}).items())}"
    with _lock:
        hit = _loaded.get(memo)
        if hit is not None:
            _loaded.move_to_end(memo)
            return hit
        out = _load(f, key, source, cc, options or {})
        _loaded[memo] = out
        while len(_loaded) > _MAX_LOADED:
            _loaded.popitem(last=False)
        return out


def compile_library(
    name: str, source: str, *, flags: Sequence[str] = (), libs: Sequence[str] = ()
) -> tuple[str | None, str]:
    """C ``source`` (no CasADi API: the caller loads it with ``ctypes``) compiled into a
    shared library, cached on disk as :func:`compile_function`'s, with ``flags`` after
    :data:`COMPILE_FLAGS` and ``libs`` (e.g. ``"-lmvec"``) before ``-lm``, both part of the
    cache key: its path and the path again as the note, or None and why (no compiler, or
    the compiler's error)."""
    cc = find_compiler()
    if cc is None:
        return None, _no_compiler()
    extra = (*flags, *libs)
    lib, note = _cached_library(name, _source_key(source, cc, extra), source, cc, extra)
    return (None if lib is None else str(lib)), note


def _no_compiler() -> str:
    wanted = os.environ.get("CC") or "gcc"
    return f"no C compiler found ({wanted!r} is not on the PATH)"


def _source_key(source: str, cc: str, extra: Sequence[str] = ()) -> str:
    """SHA-256 of the source, the compiler and its flags: the library's cache key."""
    flags = " ".join((*COMPILE_FLAGS, *extra))
    return hashlib.sha256("\n".join([source, _compiler_id(cc), flags]).encode()).hexdigest()


def _cached_library(
    name: str, key: str, source: str, cc: str, extra: Sequence[str] = ()
) -> tuple[Path | None, str]:
    """The library of ``source`` in the disk cache, compiled (with the ``extra`` flags and
    libraries) if it is not there yet: its path and the path as the note, or None and the
    compiler's error."""
    lib = cache_dir() / f"{name}_{key[:24]}.so"
    if not lib.exists():
        error = _build(lib, source, cc, extra)
        if error:
            return None, error
    return lib, str(lib)


def _load(f: ca.Function, key: str, source: str, cc: str, options: dict[str, Any]) -> Compiled:
    lib, note = _cached_library(f.name(), key, source, cc)
    if lib is None:
        return Compiled(f, "vm", note)
    try:
        return Compiled(ca.external(f.name(), str(lib), options), "c", str(lib))
    except RuntimeError as exc:  # a corrupt or foreign library in the cache
        return Compiled(f, "vm", f"could not load {lib}: {str(exc).splitlines()[-1]}")


def _build(lib: Path, source: str, cc: str, extra: Sequence[str] = ()) -> str:
    """Compile ``source`` into ``lib`` (atomically) with the ``extra`` flags and libraries
    (after the common flags, before ``-lm``); the error text, or "" on success."""
    fd, tmp = tempfile.mkstemp(suffix=".c", dir=lib.parent)
    tmp_c = Path(tmp)
    tmp_so = tmp_c.with_suffix(".so")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(source)
        cmd = [cc, *COMPILE_FLAGS, str(tmp_c), "-o", str(tmp_so), *extra, "-lm"]
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        except (OSError, subprocess.SubprocessError) as exc:
            return f"{cc} could not be run: {exc}"
        if res.returncode != 0 or not tmp_so.exists():
            tail = " ".join((res.stderr or res.stdout).split()[-40:])
            return f"{cc} failed (exit {res.returncode}): {tail}"
        os.replace(tmp_so, lib)  # atomic: another process sees the old or the new file
        return ""
    finally:
        tmp_c.unlink(missing_ok=True)
        tmp_so.unlink(missing_ok=True)
