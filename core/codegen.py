"""CasADi functions compiled to C once and cached on disk; CasADi's VM when no compiler is.

An NMPC step evaluates the model's linearisation at every shooting node: in CasADi's virtual
machine that costs 3-5x its generated C (bench/bench_nmpc.py). :func:`compiled` writes the C
of a function, compiles it with the system's C compiler and loads it as an external; the
shared object is kept under :func:`cache_dir`, named by a hash of the function's serialized
graph, the compiler command and the CasADi version, so an unchanged model compiles once per
machine (the NN model takes ~20 s with gcc -O2) and any change to the model, its options or
CasADi compiles anew. With no compiler (or ``VIPER_NO_CODEGEN=1``) the function is returned as
it is, to run in the VM, and the returned :class:`Compiled` says so: callers log it.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

#: -O2: measured as fast as -O3 on these straight-line functions, and compiles faster.
CFLAGS = ("-O2", "-fPIC", "-shared")


@dataclass(frozen=True)
class Compiled:
    """A function ready to call, and how it runs: ``"C"`` (generated, compiled) or ``"VM"``."""

    fn: ca.Function
    mode: str
    note: str = ""


def cache_dir() -> Path:
    """Where compiled functions are kept: ``$VIPER_CACHE`` or ``~/.cache/viper/codegen``."""
    root = os.environ.get("VIPER_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "viper" / "codegen"


def compiler() -> str | None:
    """The C compiler to use (``$CC``, else cc/gcc/clang on the PATH), or None."""
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return cand
    return None


def compiled(fn: ca.Function) -> Compiled:
    """``fn`` as compiled C (cached), or ``fn`` itself in the VM when that is not possible."""
    if os.environ.get("VIPER_NO_CODEGEN"):
        return Compiled(fn, "VM", "VIPER_NO_CODEGEN is set")
    cc = compiler()
    if cc is None:
        return Compiled(fn, "VM", "no C compiler found (set CC): CasADi's VM, several x slower")
    key = hashlib.sha256()
    key.update(fn.serialize().encode())
    key.update(" ".join((cc, *CFLAGS, ca.__version__)).encode())
    name = fn.name()
    so = cache_dir() / f"{name}-{key.hexdigest()[:16]}.so"
    if not so.exists():
        so.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
            gen.add(fn)
            gen.generate(tmp + os.sep)
            out = so.with_suffix(f".{os.getpid()}.tmp")  # same folder: the rename is atomic
            proc = subprocess.run([cc, *CFLAGS, str(Path(tmp) / f"{name}.c"), "-o", str(out),
                                   "-lm"], capture_output=True, text=True)
            if proc.returncode != 0:
                return Compiled(fn, "VM", f"{cc} failed ({proc.stderr.strip()[:200]}): VM")
            os.replace(out, so)  # a concurrent run never loads half a file
    return Compiled(ca.external(name, str(so)), "C", str(so))


class Buffered:
    """A CasADi function bound to preallocated numpy arrays: write the inputs in
    :attr:`args`, call, read :attr:`res`. CasADi's own call converts every numpy argument
    element by element (~80 us for a few hundred numbers, ~0.5 ms for a QP's matrices); a
    buffered call passes pointers (~5 us). Matrices are their nonzeros, column-major, as
    CasADi stores them; every input is bound (a missing one would be a null pointer)."""

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._buf, self._eval = fn.buffer()
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self._buf.set_res(i, memoryview(r))

    def arg(self, name: str) -> np.ndarray:
        return self.args[self.fn.index_in(name)]

    def out(self, name: str) -> np.ndarray:
        return self.res[self.fn.index_out(name)]

    def __call__(self) -> int:
        self._eval()
        return int(self._buf.ret())

    def stats(self) -> dict:
        return dict(self._buf.stats())
