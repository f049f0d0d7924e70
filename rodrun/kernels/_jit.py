"""numba for rodrun's kernels: the on/off switch, the disk cache, and the uncompiled twin of any kernel.

``ENABLED`` is False when numba cannot be imported or the environment sets ``RODRUN_NO_JIT=1``:
``jit`` then returns the function itself, and every kernel runs as plain Python.

:func:`uncompiled` gives the Python function of a compiled kernel whose calls to other kernels
are to *their* Python functions too (the same source, the same arithmetic, no machine code):
``engine="python"`` runs the closed loop this way. IEEE-754 double arithmetic is the same in
both (numba does not contract a * b + c into a fused multiply-add without fastmath, and the
kernels call only libm's functions through ``math``), so the two agree bit for bit; the kernels
must therefore not call numpy's BLAS/LAPACK (``@``, ``np.dot``, ``np.linalg``), whose results
depend on the library and the CPU.

The compiled code is cached on disk outside the package (``CACHE_DIR``: NUMBA_CACHE_DIR when set,
else $XDG_CACHE_HOME/rodrun/numba, else ~/.cache/rodrun/numba), so that an uninstall leaves no
``__pycache__`` behind, and stamped with the contents of all the package's kernel sources
(:func:`kernels_stamp`), since a cached kernel contains the code of the kernels it calls. A kernel
that cache lacks is loaded from ``PREBUILT_DIR``, the kernels built while pip installed rodrun
(rodrun.kernels.prebuild), if they were built for this source, numba and CPU.
"""

from __future__ import annotations

import os
import threading
import types

from . import stamp as _stamp


def _user_cache_dir() -> str:
    """$XDG_CACHE_HOME/rodrun/numba, else ~/.cache/rodrun/numba."""
    base = os.environ.get("XDG_CACHE_HOME", "").strip() or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "rodrun", "numba")


#: Where numba keeps rodrun's compiled kernels: NUMBA_CACHE_DIR when the user sets it, else a user cache
#: directory. Never the package directory (numba's default, ``rodrun/__pycache__``): files left there by
#: ``pip uninstall`` turn the directory into a namespace package that shadows a later editable install.
CACHE_DIR = os.environ.get("NUMBA_CACHE_DIR", "").strip() or _user_cache_dir()

_PACKAGE_DIR = _stamp.PACKAGE_DIR  # rodrun/

#: The kernels built at install (rodrun.kernels.prebuild, which the build backend runs while pip builds the
#: wheel): a read-only numba cache laid out by package directory (<dir relative to rodrun>/<numba's files>),
#: from which a kernel loads when CACHE_DIR lacks it. RODRUN_PREBUILT_DIR sets another (tests; a directory
#: that does not exist: none); "" looks up none (the prebuild itself).
PREBUILT_DIR = (os.environ.get("RODRUN_PREBUILT_DIR", "").strip()
                or os.path.join(_PACKAGE_DIR, "prebuilt-kernels"))

try:
    if os.environ.get("RODRUN_NO_JIT", "").strip() not in ("", "0"):
        raise ImportError("RODRUN_NO_JIT is set")
    from numba import njit as _njit

    ENABLED = True
except ImportError:  # pragma: no cover - exercised with RODRUN_NO_JIT=1
    _njit = None
    ENABLED = False


_STAMP: list = []


def kernel_sources() -> list[str]:
    """The package's source files with compiled code (those that mention ``jit``), sorted (.stamp)."""
    return _stamp.kernel_sources(_PACKAGE_DIR)


def kernels_stamp() -> str:
    """One freshness stamp for every cached kernel of the package: a hash of all of kernel_sources()
    (.stamp.kernels_stamp: a cached kernel contains the code of the kernels it calls from other files).
    Computed once per process."""
    if not _STAMP:
        _STAMP.append(_stamp.kernels_stamp(_PACKAGE_DIR))
    return _STAMP[0]


def _install_cache_locator() -> None:
    """Send numba's cache of this package's functions to CACHE_DIR (only rodrun's files; others untouched),
    stamped with kernels_stamp() (any kernel source edited: every kernel recompiles).

    A locator class ahead of numba's own in its search list (numba.core.caching). Should a
    numba version lack that hook, all numba caching of the process goes to CACHE_DIR instead.
    """
    from numba.core import caching, config

    try:
        base = caching.UserProvidedCacheLocator
        classes = caching.CacheImpl._locator_classes
    except AttributeError:  # pragma: no cover - another numba layout
        config.CACHE_DIR = CACHE_DIR
        return

    class RodrunCacheLocator(base):
        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = os.path.join(CACHE_DIR, self.get_suitable_cache_subpath(py_file))

        def get_source_stamp(self):
            return kernels_stamp()

        def get_prebuilt_path(self):
            """Where PREBUILT_DIR keeps this file's kernels (None: no prebuilt kernels are looked up)."""
            if not PREBUILT_DIR:
                return None
            return os.path.join(PREBUILT_DIR, os.path.relpath(os.path.dirname(os.path.abspath(self._py_file)),
                                                              _PACKAGE_DIR))

        @classmethod
        def from_function(cls, py_func, py_file):
            if not os.path.abspath(py_file).startswith(_PACKAGE_DIR + os.sep):
                return None
            # the source-file locator's checks (file exists, directory writable), not base's CACHE_DIR test
            return super(base, cls).from_function(py_func, py_file)

    if not any(c.__name__ == "RodrunCacheLocator" for c in classes):
        classes.insert(0, RodrunCacheLocator)


if ENABLED:
    _install_cache_locator()


_KERNEL_DISPATCHER: list = []
#: per thread, while numba compiles a rodrun kernel: one entry per kernel being compiled (nested: the callees a
#: caller's typing compiles), True for a kernel called only from compiled code (jit_internal, jit_noref)
_COMPILING = threading.local()


def _linked_only() -> list:
    stack = getattr(_COMPILING, "stack", None)
    if stack is None:
        stack = _COMPILING.stack = []
    return stack


def _kernel_dispatcher():
    """numba's CPU dispatcher with two changes to how rodrun's kernels compile (the machine code is the same
    arithmetic; see docs/design-notes.md, "First run"):

    - a call from compiled code is typed with the arguments' plain types: a constant argument (``f(x, 0)``,
      or a variable that is still the constant 0 when numba first types the call, like a loop's counter)
      would otherwise compile a second specialization of the whole kernel for ``Literal[int](0)`` besides
      the one for int64 (the stepper's act and sense compiled twice);
    - a kernel called only from compiled code (jit_internal) skips LLVM's module optimization of its own
      library: numba links every callee's module into each caller's and optimizes the caller's whole
      module again (inlining across them), so optimizing each callee's module first repeated the work at
      every level of the call tree. Its functions keep numba's per-function optimization; the kernel
      called from Python (e.g. the stepper's advance_ticks) optimizes the whole linked module once, as
      before. (A numba-internal hook, CPUCodeLibrary._optimize_final_module; without it, nothing changes.)
    - a library without an entry point of its own (a kernel without CPython wrapper, an overload's
      implementation) that is finalized while a rodrun kernel compiles gets no machine code until something
      asks for a function's address: nothing calls that code (every caller links the library's IR into its
      own module, which is optimized and code-generated as a whole), so each level of the call tree
      generated the machine code of everything below it again (the stepper's act: 1 s of 27). Its disk
      cache keeps the IR (numba's bitcode form), all a caller needs. (CPUCodeLibrary._finalize_final_module,
      serialize_using_object_code, JITCodeLibrary.get_pointer_to_function, JITCPUCodegen.set_env; see
      _needs_own_code for what is finalized as before.)
    """
    if not _KERNEL_DISPATCHER:
        from numba.core import types as nt
        from numba.core.registry import CPUDispatcher

        class KernelDispatcher(CPUDispatcher):
            def get_call_template(self, args, kws):
                return super().get_call_template(tuple(nt.unliteral(a) for a in args),
                                                 {k: nt.unliteral(v) for k, v in kws.items()})

            def compile(self, sig):
                stack = _linked_only()
                stack.append(bool(self.targetoptions.get("no_cpython_wrapper")))
                try:
                    return super().compile(sig)
                finally:
                    stack.pop()

        _skip_linked_only_module_optimization()
        _KERNEL_DISPATCHER.append(KernelDispatcher)
    return _KERNEL_DISPATCHER[0]


def _skip_linked_only_module_optimization() -> None:
    """Module optimization and machine code of a library only when needed (see _kernel_dispatcher)."""
    try:
        from numba.core.codegen import CPUCodeLibrary, JITCodeLibrary, JITCPUCodegen

        full = CPUCodeLibrary._optimize_final_module
        finalize = CPUCodeLibrary._finalize_final_module
        serialize = CPUCodeLibrary.serialize_using_object_code
        pointer = JITCodeLibrary.get_pointer_to_function
        full_set_env = JITCPUCodegen.set_env
        CPUCodeLibrary._finalize_dynamic_globals, CPUCodeLibrary._verify_declare_only_symbols  # noqa: B018
        CPUCodeLibrary.serialize_using_bitcode  # noqa: B018
    except (ImportError, AttributeError):  # pragma: no cover - another numba layout: optimize every module
        return
    if getattr(full, "_rodrun", False):
        return

    def _optimize_final_module(self):
        stack = _linked_only()
        if stack and stack[-1]:
            return  # linked into its callers, whose module optimization covers it
        full(self)

    def _finalize_final_module(self):
        if not _linked_only() or getattr(self, "_compiled_object", None) or _needs_own_code(self._final_module):
            return finalize(self)  # (a compiled object: loaded from the disk cache as machine code)
        # linked into its callers only: checked as any library, its machine code deferred until asked for
        self._finalize_dynamic_globals()
        self._verify_declare_only_symbols()
        self._rodrun_deferred = True
        self._finalized = True

    def get_pointer_to_function(self, name):
        if getattr(self, "_rodrun_deferred", False):
            fn = next((f for f in self._final_module.functions if f.name == name), None)
            if fn is None or fn.is_declaration:
                return 0  # what numba answers for a symbol the library does not define (no wrapper)
            self._rodrun_deferred = False  # machine code asked for after all: generate it now
            finalize(self)
        return pointer(self, name)

    def serialize_using_object_code(self):
        if getattr(self, "_rodrun_deferred", False):
            return self.serialize_using_bitcode()  # no object code exists; a caller needs the IR only
        return serialize(self)

    def set_env(self, env_name, env):
        if self._engine.get_global_value_address(env_name):
            full_set_env(self, env_name, env)
        # else: a deferred library's environment, which none of its code reads (_needs_own_code)

    for fn in (_optimize_final_module, _finalize_final_module, get_pointer_to_function,
               serialize_using_object_code, set_env):
        fn._rodrun = True
    CPUCodeLibrary._optimize_final_module = _optimize_final_module
    CPUCodeLibrary._finalize_final_module = _finalize_final_module
    CPUCodeLibrary.serialize_using_object_code = serialize_using_object_code
    JITCodeLibrary.get_pointer_to_function = get_pointer_to_function
    JITCPUCodegen.set_env = set_env


def _needs_own_code(module) -> bool:
    """Whether a library finalized while a rodrun kernel compiles needs machine code now: it defines an
    entry point of its own (a CPython or C wrapper, external linkage: what it links in from callees is
    linkonce_odr), has unresolved recursive references (numba fills them in at run time) or code that reads
    a NumbaEnv environment (set in the engine's copy of the module)."""
    for f in module.functions:
        if f.is_declaration:
            if f.name.startswith(".numba.unresolved$"):
                return True
        elif f.linkage.name == "external" and f.name.startswith(("_ZN7cpython", "cfunc.")):
            return True
    return any("@_ZN08NumbaEnv" in line and not line.startswith("@") for line in str(module).splitlines())


def _kernel(fn, **options):
    """A cached nopython kernel of fn (numba's njit(cache=True, nogil=True, **options), typed as above)."""
    disp = _kernel_dispatcher()(py_func=fn, locals={}, targetoptions=dict(nopython=True, nogil=True, **options))
    disp.enable_caching()
    cache = _kernel_cache_class()
    if cache is not None:
        disp._cache = cache(fn)
    return disp


_KERNEL_CACHE: list = []


def _kernel_cache_class():
    """numba's FunctionCache, loading a cached kernel without refreshing the target context first.

    numba's load_overload calls target_context.refresh(), which imports and registers every lowering
    implementation numba has (numpy's linalg, random, typed containers, ...; scipy.linalg's BLAS bindings
    among them): ~0.5 s of a 2 s warm start-up, for machine code that is already compiled. Loading needs
    only the runtime (NRT) it links against; a compile that follows a load (a cache miss) refreshes the
    context itself, as before (numba.core.compiler.compile_extra). None when numba lacks these internals:
    the stock cache then. A kernel the user cache lacks is looked up in PREBUILT_DIR (the kernels built at
    install), which is never written to."""
    if not _KERNEL_CACHE:
        try:
            from numba.core.caching import FunctionCache, IndexDataCacheFile
            from numba.core.runtime import rtsys

            FunctionCache._load_overload, FunctionCache._guard_against_spurious_io_errors  # noqa: B018
            FunctionCache._index_key, FunctionCache._impl_class.rebuild  # noqa: B018
        except (ImportError, AttributeError):  # pragma: no cover - another numba layout
            _KERNEL_CACHE.append(None)
            return None

        class KernelCache(FunctionCache):
            def load_overload(self, sig, target_context):
                rtsys.initialize(target_context)
                with self._guard_against_spurious_io_errors():
                    return self._load_overload(sig, target_context) or self._load_prebuilt(sig, target_context)

            def _load_prebuilt(self, sig, target_context):
                """The kernel built at install (PREBUILT_DIR), read as numba reads its own cache: the same
                index key (signature, CPU name and features, bytecode) and source stamp, so that machine code
                built for another CPU, numba or source is not found."""
                locator = self._impl.locator
                path = getattr(locator, "get_prebuilt_path", lambda: None)() if self._enabled else None
                if path is None:
                    return None
                prebuilt = IndexDataCacheFile(path, self._impl.filename_base, locator.get_source_stamp())
                data = prebuilt.load(self._index_key(sig, target_context.codegen()))
                return None if data is None else self._impl.rebuild(target_context, data)

        _KERNEL_CACHE.append(KernelCache)
    return _KERNEL_CACHE[0]


def jit(fn):
    """njit(cache=True, nogil=True) when numba is available; the plain Python function otherwise. No cfunc
    wrapper (numba's C-ABI entry point for passing a kernel as a first-class function value, which rodrun
    never does): building and compiling it cost ~3 % of a first run."""
    return _kernel(fn, _nrt=True, no_cfunc_wrapper=True) if _njit is not None else fn


def jit_internal(fn):
    """jit for a kernel called only from compiled code: no CPython wrapper is built (building the wrapper that
    unboxes a record argument costs a large part of a kernel's compile time) and its library is optimized
    with its callers' (above). The Python side calls its uncompiled twin, or a jit kernel that calls it; never
    the kernel itself, nor through a module attribute in a kernel's source (``mod.kernel(...)``: the
    uncompiled twin replaces global names only, and calling a kernel without its wrapper from Python crashes)."""
    return _kernel(fn, no_cpython_wrapper=True, no_cfunc_wrapper=True, _nrt=True) if _njit is not None else fn


def jit_noref(fn):
    """jit_internal compiled without reference counting (numba's ``_nrt=False``), for a kernel called only from
    compiled code that allocates no array itself (the kernels it calls may). numba otherwise increments and
    decrements, atomically, the reference count of every array a function receives (each array of a record
    argument too) on every call: a call taking a rod record and ten arrays costs ~30 atomic operations,
    which added up to ~20 % of a closed-loop tick. The caller keeps the arrays alive for the call. A kernel
    it calls inherits the setting unless it sets its own: ``jit`` and ``jit_internal`` say ``_nrt=True``, so
    they may allocate whoever calls them; ``jit_inline`` helpers are compiled into their caller."""
    return _kernel(fn, no_cpython_wrapper=True, no_cfunc_wrapper=True, _nrt=False) if _njit is not None else fn


def jit_inline(fn):
    """jit, inlined into its callers by numba (a per-link helper called inside a hot loop)."""
    return _njit(cache=True, nogil=True, inline="always")(fn) if _njit is not None else fn


# ------------------------------------------------------------------ the uncompiled twins
def _is_kernel(obj) -> bool:
    """A compiled kernel (a numba dispatcher) or a plain function of rodrun.kernels (e.g. a dispatch stub)."""
    if hasattr(obj, "py_func") and hasattr(obj, "signatures"):
        return True
    return isinstance(obj, types.FunctionType) and obj.__module__.startswith("rodrun.kernels")


_TWINS: dict[int, types.FunctionType] = {}
_GLOBALS: dict[int, dict] = {}


_FILLED: set[int] = set()


def _twin_globals_shell(module_globals: dict) -> dict:
    """The (shared) twin globals of a module: a copy of its globals, kernels replaced by _twin_globals."""
    key = id(module_globals)
    g = _GLOBALS.get(key)
    if g is None:
        g = _GLOBALS[key] = dict(module_globals)
    return g


def _twin_globals(module_globals: dict) -> dict:
    """A module's globals in which every kernel is its uncompiled twin (built once, shared by its twins)."""
    g = _twin_globals_shell(module_globals)
    key = id(module_globals)
    if key not in _FILLED:
        _FILLED.add(key)
        for name, value in module_globals.items():
            if _is_kernel(value):
                g[name] = uncompiled(value)
    return g


def uncompiled(fn):
    """The Python function of kernel ``fn`` with every kernel it calls (by a global name) uncompiled too."""
    if not _is_kernel(fn):
        return fn
    py = getattr(fn, "py_func", fn)
    twin = _TWINS.get(id(py))
    if twin is None:
        # the module's twin globals are filled after this twin exists (a kernel calling itself, or two
        # modules' kernels calling each other, find the twins already made)
        twin = types.FunctionType(py.__code__, _twin_globals_shell(py.__globals__), py.__name__, py.__defaults__,
                                  py.__closure__)
        _TWINS[id(py)] = twin
        _twin_globals(py.__globals__)
        twin.__kwdefaults__ = py.__kwdefaults__
        twin.__doc__ = py.__doc__
    return twin
