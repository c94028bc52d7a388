"""The system C compiler, and a cache of the shared libraries it builds.

One compiler is found (:func:`find_compiler`: ``$CC`` or ``cc``), flags are checked against the
ones that would break bit-faithful arithmetic (:func:`check_flags`), and every shared library the
package builds (generated controllers, the RTI step, the EKF update, the plant kernels) goes
through :func:`cached_library`: written to a folder named by the hash of its sources, compiler and
flags, compiled to a private name, then renamed, so concurrent processes never see half a library.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from typing import Mapping, Sequence

#: Flags of the shared library: C99, optimized, no contraction into FMA (bit-faithful arithmetic).
DEFAULT_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off")


class CompilerError(RuntimeError):
    """No C compiler, or the generated code did not compile."""


#: Flags that let the compiler assume no NaN or flush subnormals (``-ffast-math`` and its parts).
UNSAFE_FLAGS = ("-ffast-math", "-Ofast", "-ffinite-math-only", "-funsafe-math-optimizations")


def check_flags(flags: Sequence[str]) -> tuple[str, ...]:
    """``flags`` as a tuple; a :class:`CompilerError` for the ones that break the generated code.

    Parameters
    ----------
    flags : sequence of str
        Compiler flags of a :class:`CompiledController`'s library.

    Examples
    --------
    >>> check_flags(["-std=c99", "-O3"])
    ('-std=c99', '-O3')
    """
    if isinstance(flags, str):
        raise CompilerError(f"flags must be a sequence of flags, e.g. ('-std=c99', '-O2'), got the string {flags!r}")
    flags = tuple(str(f) for f in flags)
    bad = [f for f in flags if f in UNSAFE_FLAGS]
    if bad:
        raise CompilerError(f"flags {bad} are refused: a shared library built with them sets flush-to-zero for the "
                            f"whole Python process when loaded, and the generated code's missing-sample test "
                            f"(isfinite) is optimized away; compile firmware with them yourself if you must "
                            f"(examples/embedded/README.md)")
    return flags


def find_compiler(compiler: str | None = None) -> str:
    """The path of the C compiler: ``compiler``, else ``$CC``, else ``cc``; a :class:`CompilerError` if none.

    Parameters
    ----------
    compiler : str, optional
        A compiler name or path (default: the ``CC`` environment variable, else ``cc``).
    """
    wanted = compiler or os.environ.get("CC") or "cc"
    found = shutil.which(wanted)
    if found is None:
        raise CompilerError(f"no C compiler {wanted!r} on this machine (shutil.which found none): install one "
                            f"(e.g. apt-get install gcc) or pass compiler='/path/to/cc'")
    return found


def compile_shared(source: str, output: str, compiler: str | None = None,
                   flags: Sequence[str] = DEFAULT_FLAGS) -> str:
    """Compile ``source`` into the shared library ``output``; its path.

    Parameters
    ----------
    source : str
        A generated ``name.c`` (its header beside it).
    output : str
        The library to write.
    compiler : str, optional
        See :func:`find_compiler`.
    flags : sequence of str
        Compiler flags (``-shared -fPIC`` and ``-lm`` are added).
    """
    cc = find_compiler(compiler)
    cmd = [cc, *flags, "-shared", "-fPIC", "-o", output, source, "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise CompilerError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr.strip()}")
    return output


def _cache_dir() -> str:
    return os.path.join(tempfile.gettempdir(), f"mfpc_casadi_codegen_{os.getuid() if hasattr(os, 'getuid') else 0}")


def cached_library(name: str, files: Mapping[str, bytes], source: str, compiler: str | None = None,
                   flags: Sequence[str] = DEFAULT_FLAGS, prefix: str = "") -> str:
    """``lib<name>.so`` built from ``files`` once per content, compiler and flags (the cache dir).

    The files are written into a folder named by their hash; ``source`` (one of them) is compiled
    to a private name, then renamed, so a concurrent run never loads a half-written library.

    Parameters
    ----------
    name : str
        The library's name.
    files : mapping of str to bytes
        File name -> content (sources and headers).
    source : str
        The file of ``files`` to compile.
    compiler : str, optional
        See :func:`find_compiler`.
    flags : sequence of str
        Compiler flags.
    prefix : str
        Prefix of the cache folder's name.
    """
    cc = find_compiler(compiler)
    digest = hashlib.sha256()
    for content in files.values():
        digest.update(content)
    digest.update(repr((cc, tuple(flags))).encode())
    where = os.path.join(_cache_dir(), prefix + digest.hexdigest()[:20])
    library = os.path.join(where, f"lib{name}.so")
    if not os.path.exists(library):
        os.makedirs(where, exist_ok=True)
        for file_name, content in files.items():
            with open(os.path.join(where, file_name), "wb") as fh:
                fh.write(content)
        partial = os.path.join(where, f".lib{name}.{os.getpid()}.so")
        compile_shared(os.path.join(where, source), partial, cc, flags)
        os.replace(partial, library)
    return library


