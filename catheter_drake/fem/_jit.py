"""The one way the core compiles its hot passes: numba ``njit`` with an on-disk cache.

Kernels compile at their first call and are cached next to their module (numba's
``cache=True``), so only the first run after an install pays for compilation. The first
compilation of a process prints one line to stderr, so a user is not left wondering why
the first step takes seconds.
"""
from __future__ import annotations

import sys

import numba
from numba.core import event

__all__ = ["njit", "ensure_compiled", "compile_all"]

MESSAGE = "compiling FE kernels (first run only)…"
FRICTION_MESSAGE = "compiling the friction kernels (first use only)…"


def _cheap_shape_error() -> None:
    """Make numba's slice assignments (in this process) raise numba's own message for
    targets without strings on a shape mismatch ("cannot assign slice from input of
    different size", no shapes): formatting the shapes compiles numba's string machinery,
    3-4 s of CPU in each process that compiles a slice assignment. Done before a process's
    first compilation of a package kernel."""
    from numba.core.registry import cpu_target
    from numba.np import arrayobj
    cpu_target.target_context.refresh()   # (numba's registries, as its compiler loads them)
    fnty = cpu_target.typing_context.resolve_value_type(arrayobj.raise_with_shape_context)
    for t in fnty.templates:
        if getattr(t, "_overload_func", None) is arrayobj.ol_raise_with_shape_context_cpu:
            t._overload_func = staticmethod(arrayobj.ol_raise_with_shape_context_generic)


class _FirstCompile(event.Listener):
    """At the first cache miss of a catheter_drake kernel: prints :data:`MESSAGE` (once a
    process) and makes slice assignments' shape error cheap to compile (:func:`_cheap_shape_error`)."""

    said = False
    patched = False

    def on_start(self, ev):
        if (_FirstCompile.said and _FirstCompile.patched) or ev.data is None:
            return
        disp = ev.data.get("dispatcher")
        mod = getattr(getattr(disp, "py_func", None), "__module__", "") or ""
        if not mod.startswith("catheter_drake"):
            return
        if not _FirstCompile.patched:
            _FirstCompile.patched = True
            _cheap_shape_error()
        if not _FirstCompile.said:
            _FirstCompile.said = True
            print(MESSAGE, file=sys.stderr, flush=True)

    def on_end(self, ev):
        pass


event.register("numba:compile", _FirstCompile())


def njit(fn=None, **kw):
    """``numba.njit(cache=True, nogil=True, error_model="numpy")`` (options may be added),
    its on-disk cache loading as :class:`_Cache` does."""
    kw.setdefault("cache", True)
    kw.setdefault("nogil", True)
    kw.setdefault("error_model", "numpy")
    if fn is None:
        return lambda f: njit(f, **kw)
    cache = kw.pop("cache")
    disp = numba.njit(**kw)(fn)
    if cache:
        disp._cache = _Cache(disp.py_func)   # (what numba's Dispatcher.enable_caching does, with our class)
    return disp


# ----------------------------------------------------------------------------- loading
# A later run's cost is mostly numba loading the cached kernels. numba's cache loads each
# kernel's machine code and, before that, (1) refreshes the target context: imports every
# typing and lowering registry of numba (numba.np.linalg's BLAS check imports scipy.linalg),
# which only compiling needs (numba's compiler refreshes the context itself before
# compiling), and (2) parses the kernel's whole LLVM bitcode (its callees' included) and
# lists its symbols, which only linking the kernel into a caller compiled later needs. The
# cache below does neither at load: it starts numba's runtime (NRT, which the machine code
# calls) and loads the machine code; the bitcode is parsed if a caller is compiled.

from numba.core import caching as _caching, compiler as _compiler   # noqa: E402
from numba.core.codegen import JITCodeLibrary as _JITCodeLibrary   # noqa: E402


class _Library(_JITCodeLibrary):
    """A kernel's code library loaded from the cache: machine code, and the bitcode (for
    linking into a caller compiled later) parsed at its first use."""

    _bitcode = None

    def _get_module_for_linking(self):
        if self._shared_module is None and self._bitcode is not None:
            from llvmlite import binding
            self._shared_module = binding.parse_bitcode(self._bitcode)
            self._bitcode = None
            self._codegen._engine._load_defined_symbols(self._shared_module)
        return super()._get_module_for_linking()

    def get_pointer_to_function(self, name):
        if self._bitcode is not None and not self._codegen._engine.is_symbol_defined(name):
            self._get_module_for_linking()   # (its symbols listed)
        return super().get_pointer_to_function(name)


class _CacheImpl(_caching.CompileResultCacheImpl):
    """numba's compile-result cache, rebuilding a nopython kernel with :class:`_Library`."""

    def rebuild(self, target_context, payload):
        # payload: CompileResult._reduce() of numba 0.5x-0.6x; anything else numba's way
        if len(payload) != 9 or payload[0][1] != "object" or payload[4] or payload[5] or payload[7]:
            target_context.refresh()   # (as numba's load_overload does)
            return super().rebuild(target_context, payload)
        (name, _, (object_code, bitcode)), fndesc, env, signature, _, lifted, typeann, _, envs = payload
        codegen = target_context.codegen()
        lib = _Library(codegen, name)
        lib.enable_object_caching()
        lib._set_compiled_object(object_code)
        lib._bitcode = bitcode
        lib._finalize_final_module()
        codegen._engine._defined_symbols.add(fndesc.llvm_cpython_wrapper_name)
        cres = _compiler.CompileResult(
            target_context=target_context, typing_context=target_context.typing_context, library=lib,
            environment=env, entry_point=target_context.get_executable(lib, fndesc, env), fndesc=fndesc,
            type_annotation=typeann, signature=signature, objectmode=False, lifted=lifted, typing_error=None,
            call_helper=None, metadata=None, reload_init=[], referenced_envs=envs)
        for e in envs:
            codegen.set_env(e.env_name, e)
        return cres


class _Cache(_caching.FunctionCache):
    """numba's on-disk cache of a kernel (same files, same index), loading without the
    context refresh and the bitcode parse (see above)."""

    _impl_class = _CacheImpl

    def load_overload(self, sig, target_context):
        from numba.core.runtime import rtsys
        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)


# ----------------------------------------------------------------------------- first run
# The first run after an install compiles every kernel (about a minute on one core). The
# kernels fall into trees (contact detection, the fused linearisation, the inverse and its
# mode search, the LCP and friction solvers), so :func:`compile_all` compiles them in
# parallel worker processes, group after group of :mod:`catheter_drake.cli.compile`, each
# filling numba's on-disk cache, a group that calls another's kernels after it (it then
# loads them from the cache instead of compiling them again); the caller then loads them
# from it. A stamp in the cache (the kernel modules' sizes and modification times, as
# numba's own cache checks them, and the numba and Python versions) records a complete
# compilation, and a lock file serialises processes that start together (a study's
# workers).
#
# numba's cache checks only a kernel's own source file: a kernel that calls (and so has
# compiled into it) a kernel of another module keeps its cached code when that module
# changes. So when the stamp differs, the cache entries of every changed module and of
# every module whose kernels call into it (transitively) are removed before compiling.
#
# The kernels come in two sets (:data:`KERNEL_SETS`), each with its own stamp: the core
# (every FE model compiles it ahead at its construction) and the Coulomb contact friction
# solve with its inverse, which only models with wall friction use (about a third of the
# compilation): their entry points compile that set ahead at their first call. The core's
# compilation removes the stale cache entries of both sets (and so the friction stamp).

ENV_SWITCH = "CATHETER_DRAKE_PRECOMPILE"
"""Environment variable: ``0`` turns the parallel first-run compilation off (each kernel
then compiles in the process at its first call, as numba does by itself)."""

_KERNEL_MODULES = ("fem/model.py", "fem/banded.py", "fem/so3.py", "fem/contacts.py", "fem/beam.py",
                   "fem/cables.py", "geometry/centreline.py", "geometry/environment.py",
                   "control/fem_controller.py", "control/mode_qp.py", "control/friction.py",
                   "control/friction_inverse.py", "control/lcp.py")
"""The modules that define kernels (tests/test_compile.py checks the list against the
sources), relative to the package folder."""
_STAMP = "catheter_drake_kernels.stamp"
KERNEL_SETS = {"core": ("mode_qp", "lcp", "inverse", "cables", "model", "detection"),
               "friction": ("friction", "friction_plan", "solvers")}
"""The groups of :mod:`catheter_drake.cli.compile` in each set of kernels compiled ahead
together (each set's stamp: ``catheter_drake_kernels.stamp`` for the core,
``catheter_drake_kernels.<set>.stamp`` for another)."""
_checked = set()


def _stamp_name(kernel_set: str) -> str:
    return _STAMP if kernel_set == "core" else f"catheter_drake_kernels.{kernel_set}.stamp"


def _package_dir():
    import os
    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _stamp_text() -> str:
    import os
    import platform
    root = _package_dir()
    lines = [f"numba {numba.__version__}", f"python {platform.python_version()} {sys.platform} {platform.machine()}"]
    for rel in _KERNEL_MODULES:
        st = os.stat(os.path.join(root, rel))
        lines.append(f"{rel} {st.st_mtime_ns} {st.st_size}")
    return "\n".join(lines) + "\n"


def _cache_probe():   # never called: its cache locator names this folder's cache
    return 0


def cache_dir():
    """The folder numba caches this package's FE kernels in (``NUMBA_CACHE_DIR`` or the
    package's ``__pycache__``), or None when caching is off or the folder is not writable."""
    import os
    if numba.config.DISABLE_JIT:
        return None
    try:
        path = numba.njit(cache=True)(_cache_probe)._cache._cache_path
        os.makedirs(path, exist_ok=True)
    except (AttributeError, OSError):
        return None
    return path if os.access(path, os.W_OK) else None


def _read(path) -> str | None:
    try:
        with open(path) as f:
            return f.read()
    except OSError:
        return None


def ensure_compiled(jobs: int | None = None, kernel_set: str = "core") -> None:
    """Compile the kernels of ``kernel_set`` (:data:`KERNEL_SETS`; the core first) now, in
    parallel (:func:`compile_all`), unless the cache already holds this version's; called
    where they are first used (FEModel for the core, the friction solves' entry points).
    Cheap after the first call of a process. Off with ``CATHETER_DRAKE_PRECOMPILE=0``."""
    if kernel_set in _checked:
        return
    if kernel_set not in KERNEL_SETS:
        raise ValueError(f"ensure_compiled: kernel_set {kernel_set!r} is not one of {sorted(KERNEL_SETS)}")
    if kernel_set != "core":
        ensure_compiled(jobs)
    _checked.add(kernel_set)
    import os
    if os.environ.get(ENV_SWITCH, "1") == "0":
        return
    path = cache_dir()
    if path is None:
        return
    want = _stamp_text()
    if _read(os.path.join(path, _stamp_name(kernel_set))) == want:
        return
    compile_all(jobs, path, want, kernel_sets=(kernel_set,))


def compile_all(jobs: int | None = None, path: str | None = None, want: str | None = None,
                quiet: bool = False, kernel_sets=tuple(KERNEL_SETS)) -> bool:
    """Compile the FE kernels of ``kernel_sets`` (:data:`KERNEL_SETS`; the core too when its
    stamp is not current) in parallel worker processes (``jobs`` of them, default: the
    CPU count; ``catheter-compile --fan-out`` runs them) into numba's cache and write their
    stamps; returns whether every group compiled. A failed group is not fatal: its kernels
    then compile at their first call."""
    import os
    import subprocess
    path = cache_dir() if path is None else path
    if path is None:
        return False
    want = _stamp_text() if want is None else want
    stamps = {k: os.path.join(path, _stamp_name(k)) for k in KERNEL_SETS}
    lock = _lock(os.path.join(path, _STAMP + ".lock"))
    try:
        todo = [k for k in KERNEL_SETS if (k in kernel_sets or k == "core") and _read(stamps[k]) != want]
        if not todo:   # (another process compiled them while this one waited)
            return True
        if "core" in todo:   # stale entries of every set go; so do the other sets' stamps
            _clear_stale(_read(stamps["core"]), want)
            for k, f in stamps.items():
                if k != "core" and os.path.exists(f):
                    os.remove(f)
            todo = [k for k in KERNEL_SETS if k in kernel_sets or k == "core"]
        if not quiet and "core" not in todo:
            print(FRICTION_MESSAGE, file=sys.stderr, flush=True)
        elif not quiet and not _FirstCompile.said:
            _FirstCompile.said = True
            print(MESSAGE, file=sys.stderr, flush=True)
        # the workers import this very package (its folder first on their path) and do not
        # start workers of their own
        root = os.path.dirname(_package_dir())
        env = dict(os.environ, **{ENV_SWITCH: "0"})
        env["PYTHONPATH"] = os.pathsep.join([root] + [q for q in [os.environ.get("PYTHONPATH")] if q])
        groups = ",".join(g for k in todo for g in KERNEL_SETS[k])
        args = [sys.executable, "-m", "catheter_drake.cli.compile", "--fan-out",
                "--jobs", str(jobs or os.cpu_count() or 1), "--groups", groups]
        ok = subprocess.run(args, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL).returncode == 0
        if ok:
            for k in todo:
                tmp = f"{stamps[k]}.{os.getpid()}"
                with open(tmp, "w") as f:
                    f.write(want)
                os.replace(tmp, stamps[k])
        return ok
    finally:
        lock.close()


def _lock(path):
    """An exclusive advisory lock on ``path`` (held until the returned file is closed)."""
    f = open(path, "a")
    try:
        import fcntl
        fcntl.flock(f, fcntl.LOCK_EX)
    except (ImportError, OSError):
        pass   # no advisory locks here: concurrent processes may compile the same kernels
    return f


def _module_name(rel: str) -> str:
    return "catheter_drake." + rel[:-3].replace("/", ".")


def kernel_dependencies() -> dict[str, set[str]]:
    """{kernel module: the other kernel modules whose kernels its kernels may call}: the
    kernels and kernel modules among each module's globals (dotted names)."""
    import importlib
    from numba.core.registry import CPUDispatcher
    names = {_module_name(rel) for rel in _KERNEL_MODULES}
    deps = {}
    for name in names:
        found = set()
        for v in vars(importlib.import_module(name)).values():
            if isinstance(v, CPUDispatcher):
                found.add(v.py_func.__module__)
            elif getattr(v, "__name__", None) in names and type(v).__name__ == "module":
                found.add(v.__name__)
        deps[name] = (found & names) - {name}
    return deps


def stale_modules(old: str | None, new: str) -> set[str]:
    """The kernel modules whose cached kernels may be out of date between the stamps
    ``old`` and ``new``: the changed ones and those that call into them, transitively
    (all of them without an old stamp, or when numba or Python changed)."""
    def entries(text):   # {module file: its line}; the version lines keyed by themselves
        out = {}
        for ln in (text or "").splitlines():
            head = ln.split(" ", 1)[0]
            out[head if head.endswith(".py") else ln] = ln
        return out
    a, b = entries(old), entries(new)
    every = {_module_name(rel) for rel in _KERNEL_MODULES}
    if old is None or any(k not in a for k in b if not k.endswith(".py")):
        return every
    changed = {_module_name(k) for k in b if k.endswith(".py") and a.get(k) != b[k]}
    deps = kernel_dependencies()
    while True:
        more = {m for m, d in deps.items() if d & changed} - changed
        if not more:
            return changed
        changed |= more


def _clear_stale(old: str | None, new: str) -> None:
    """Remove the numba cache files (index and code) of :func:`stale_modules`."""
    import importlib
    import os
    from numba.core.registry import CPUDispatcher
    for name in stale_modules(old, new):
        mod = importlib.import_module(name)
        disp = next((v for v in vars(mod).values()
                     if isinstance(v, CPUDispatcher) and v.py_func.__module__ == name), None)
        path = getattr(getattr(disp, "_cache", None), "_cache_path", None)
        if path is None or not os.path.isdir(path):
            continue
        prefix = name.rsplit(".", 1)[1] + "."
        for f in os.listdir(path):
            if f.startswith(prefix) and (f.endswith(".nbi") or f.endswith(".nbc")):
                try:
                    os.remove(os.path.join(path, f))
                except OSError:
                    pass
