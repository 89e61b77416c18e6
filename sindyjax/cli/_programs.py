"""Compiled programs kept on disk across processes: the ``sindyjax`` command's warm runs.

JAX's persistent compilation cache saves XLA's compilation only. Every run still traces the
Python function, lowers it to StableHLO and hashes the module to look it up: 0.8 s of a warm
``sindyjax control`` (nine programs) and most of what a warm ``discover`` does after its
imports. The package declares the programs a command runs with ``sindyjax._jit`` (plain
:func:`equinox.filter_jit` and :func:`jax.jit`, with a hook for a store). :func:`enable`,
which only the console script calls (with its cache on), installs this module's store there;
the package never imports this module, and a library user's process never reads or writes
this folder. Once enabled, a declared program's call from outside any trace is looked up by a
key of everything the trace depends on, and a hit loads the compiled executable
(``jax.experimental.serialize_executable``) without tracing or lowering anything.

The key (SHA-256) is made of:

- the program: the function's module and qualified name, and an explicit ``key`` for a
  function that closes over values (built by a factory);
- its arguments: the tree structure, each array's shape, dtype and weak type, and every static
  value described by :func:`describe` (Python scalars, strings, tuples, dicts, enums,
  module-level functions and classes, dataclasses of those);
- the code: the size and modification time of each sindyjax source file (an edited checkout
  never loads a program of its old code), Python's version and every installed distribution
  (the dist-info folders beside JAX, equinox and NumPy);
- the configuration: JAX's trace options (float64 on or off, matmul precision, promotion rules,
  debug flags; read at each call, ``jax.enable_x64`` is thread-local), ``EQX_ON_ERROR`` and
  ``XLA_FLAGS``, the platform, device kind and count, and the CPU (model and instruction-set
  flags).

A value that cannot be described this way (a lambda, a closure, an object without a stable
description), an argument that is a tracer or a sharded array takes the plain path: the jitted
function, as if nothing were enabled. A program that cannot be serialised (one with a host
callback) runs from memory and is not written. A file that cannot be read is deleted and the
program compiled again. The files are pickles, loaded with the same trust as JAX's own cache in
the user's cache folder.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import inspect
import os
import pickle
import platform
import sys
import types
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from .. import _jit

__all__ = ["describe", "describe_tree", "enable", "enabled"]

_FOLDER: list[Path | None] = [None]
_MEMORY: dict[str, tuple] = {}  # key -> (compiled, template), this process's programs
_MAX_FILES = 256  # oldest programs beyond this are removed when a new one is written


def enable(folder: str | os.PathLike | None) -> None:
    """Keep compiled programs in ``folder`` (created if missing); ``None`` turns it off.

    Called by the console script with its cache on (``<cache dir>/programs``). Library code
    never calls it.
    """
    if folder is None:
        _FOLDER[0] = None
        _jit.install(None)
        return
    path = Path(folder)
    path.mkdir(parents=True, exist_ok=True)
    _FOLDER[0] = path
    _jit.install(_STORE)


def enabled() -> Path | None:
    """The program folder, or ``None`` when programs are not kept."""
    return _FOLDER[0]


class _Unstable(Exception):
    """A value without a description that is the same in every process."""


_NEVER = "<a key without a stable description: always the plain path>"


def describe(value) -> str:
    """A description of a static value that is the same in every process, or ``_Unstable``.

    Two values with the same description trace the same program (given the same code): scalars
    by type and ``repr`` (a float's ``repr`` is exact), containers element by element, enums by
    class and name, functions and classes by module and qualified name when the module holds
    that very object (not a lambda, a closure or a bound method), ``functools.partial`` by its
    parts, dataclasses by class and fields.
    """
    t = type(value)
    if value is None or t in (bool, int, float, complex, str, bytes):
        return f"{t.__name__}:{value!r}"
    if t in (tuple, list):
        return f"{t.__name__}({','.join(describe(v) for v in value)})"
    if t is dict:
        items = sorted(f"{describe(k)}={describe(v)}" for k, v in value.items())
        return f"dict({','.join(items)})"
    if t is frozenset:
        return f"frozenset({','.join(sorted(describe(v) for v in value))})"
    if isinstance(value, enum.Enum):
        return f"enum:{_global_name(t)}.{value.name}"
    if isinstance(value, np.dtype):
        return f"dtype:{value.str}"
    if isinstance(value, _jit.Declared):  # a program passed as a static argument of another
        key = None if value.key is None else describe(value.key)
        name = f"{value.fun.__module__}.{value.fun.__qualname__}"
        return f"program:{name}:{key}:{sorted(value.static)}"
    if isinstance(value, (types.FunctionType, type)):
        return f"global:{_global_name(value)}"
    if isinstance(value, functools.partial):
        return f"partial({describe(value.func)},{describe(value.args)},{describe(value.keywords)})"
    if dataclasses.is_dataclass(value):
        fields = ",".join(
            f"{f.name}={describe(getattr(value, f.name))}" for f in dataclasses.fields(value)
        )
        return f"dataclass:{_global_name(t)}({fields})"
    if not getattr(value, "__dict__", True) and not getattr(t, "__slots__", ()):
        return f"stateless:{_global_name(t)}"  # a sentinel (equinox's missing field)
    raise _Unstable(f"{t.__module__}.{t.__qualname__}")


def describe_tree(tree) -> str:
    """:func:`describe` of a tree structure: each node's type and static data, ``*`` for a
    leaf (``str`` of a tree structure prints static functions with their addresses)."""
    node = tree.node_data()
    if node is None:
        return "*"
    kind, aux = node
    if kind is type(None):
        return "None"
    children = ",".join(describe_tree(c) for c in tree.children())
    return f"{_global_name(kind)}[{describe(aux)}]({children})"


def _global_name(obj) -> str:
    module, qualname = getattr(obj, "__module__", None), getattr(obj, "__qualname__", "")
    found = sys.modules.get(module) if module else None
    for part in qualname.split("."):
        found = getattr(found, part, None)
    if found is not obj:  # a lambda, a closure, a local class: nothing names it across runs
        raise _Unstable(qualname)
    return f"{module}.{qualname}"


def _source_files(root: Path | None = None) -> list[str]:
    """Size and modification time of every source file of the package (or of ``root``)."""
    root = Path(__file__).parents[1] if root is None else Path(root)
    entries = []
    for path in sorted(root.rglob("*.py")):
        st = path.stat()
        entries.append(f"{path.relative_to(root)}:{st.st_size}:{st.st_mtime_ns}")
    return entries


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags", "Features"))]
        return hashlib.sha256("".join(sorted(set(lines))).encode()).hexdigest()
    except OSError:
        return platform.processor()


@functools.lru_cache(maxsize=1)
def _environment() -> str:
    """Everything of the process that a trace or an executable depends on, but JAX's trace
    options (once per process: 14 ms, mostly the backend's start, which the first program
    pays anyway)."""
    # Every installed distribution's name and version (the dist-info folders next to JAX,
    # equinox and NumPy): one listing, where importlib.metadata took 11-14 ms.
    sites = {Path(m.__file__).parent.parent for m in (jax, eqx, np)}
    installed = sorted(
        f"{site}/{name}"
        for site in sites
        for name in (os.listdir(site) if site.is_dir() else ())
        if name.endswith((".dist-info", ".egg-info"))
    )
    devices = jax.devices()
    parts = [
        sys.version,
        *installed,
        repr({k: os.environ.get(k) for k in ("EQX_ON_ERROR", "XLA_FLAGS", "JAX_PLATFORMS")}),
        repr([(d.platform, d.device_kind) for d in devices]),
        str(jax.process_count()),
        platform.machine(),
        _cpu(),
        *_source_files(),
    ]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


_CONFIG = (
    "jax_enable_x64",
    "jax_default_matmul_precision",
    "jax_numpy_rank_promotion",
    "jax_numpy_dtype_promotion",
    "jax_debug_nans",
    "jax_debug_infs",
    "jax_enable_checks",
    "jax_default_prng_impl",
)


def _config() -> str:
    """JAX's options that change a trace, read at each call: some are thread-local contexts
    (``jax.enable_x64``, which :func:`sindyjax.precision` uses)."""
    return repr([getattr(jax.config, name, None) for name in _CONFIG])


@dataclasses.dataclass(frozen=True)
class _Slot:
    """Where the i-th array of a program's output goes (in a pickled output template)."""

    index: int


class _Program:
    """A declared program whose compiled executables may be kept on disk (see the module)."""

    def __init__(self, declared: _jit.Declared):
        fun = declared.fun
        self._fun, self._jitted, self._filter = fun, declared.jitted, declared.filter
        self._signature = None if self._filter else inspect.signature(fun)
        self._static = frozenset(declared.static)
        self._name = f"{fun.__module__}.{fun.__qualname__}"
        try:
            self._key = None if declared.key is None else describe(declared.key)
        except _Unstable:  # e.g. a user's effect with a lambda for its terms
            self._key = _NEVER

    def __call__(self, *args, **kwargs):
        if _FOLDER[0] is None or self._key is _NEVER or jax.config.jax_disable_jit:
            return self._jitted(*args, **kwargs)
        try:
            key, dynamic, build = self._split(args, kwargs)
        except _Unstable:
            return self._jitted(*args, **kwargs)
        compiled, template = (
            _MEMORY.get(key) or self._load(key) or self._compile(key, dynamic, build)
        )
        arrays = compiled(*dynamic)
        return jax.tree.map(
            lambda leaf: arrays[leaf.index] if _is_slot(leaf) else leaf, template, is_leaf=_is_slot
        )

    def _split(self, args, kwargs):
        """The key, the dynamic leaves and a function that rebuilds the call from them."""
        if self._filter:
            leaves, tree = jax.tree.flatten((args, kwargs))
            is_dynamic = [eqx.is_array(leaf) for leaf in leaves]
        else:
            bound = self._signature.bind(*args, **kwargs)
            names = list(bound.arguments)
            values = [bound.arguments[n] for n in names]
            dyn = [n not in self._static for n in names]
            leaves, tree = jax.tree.flatten(
                [v if d else None for v, d in zip(values, dyn, strict=True)]
            )
            is_dynamic = [True] * len(leaves)
            statics = [describe(v) for v, d in zip(values, dyn, strict=True) if not d]
        text = describe_tree(tree)
        parts = [_environment(), _config(), self._name, str(self._key), text]
        dynamic = []
        for leaf, d in zip(leaves, is_dynamic, strict=True):
            if not d:
                parts.append(describe(leaf))
                continue
            if isinstance(leaf, jax.core.Tracer):
                raise _Unstable("tracer")
            if isinstance(leaf, jax.Array):
                if len(leaf.sharding.device_set) != 1:
                    raise _Unstable("sharded")
                parts.append(f"{leaf.shape}{leaf.dtype}{int(leaf.weak_type)}")
            elif isinstance(leaf, (np.ndarray, np.generic)):  # traced as a strong type
                parts.append(f"{leaf.shape}{leaf.dtype}0")
            else:  # a Python scalar passed to jax.jit: a weakly typed scalar
                parts.append(f"py:{type(leaf).__name__}")
            dynamic.append(leaf)
        if not self._filter:
            parts.append(repr(names))
            parts.append(repr(statics))

            def build(dyn_leaves):
                filled = jax.tree.unflatten(tree, dyn_leaves)
                call = [f if d else v for f, v, d in zip(filled, values, dyn, strict=True)]
                b = inspect.BoundArguments(self._signature, dict(zip(names, call, strict=True)))
                return b.args, b.kwargs
        else:

            def build(dyn_leaves):
                it = iter(dyn_leaves)
                full = [next(it) if d else leaf for leaf, d in zip(leaves, is_dynamic, strict=True)]
                return jax.tree.unflatten(tree, full)

        key = hashlib.sha256("\x00".join(parts).encode()).hexdigest()[:40]
        return key, dynamic, build

    def _load(self, key):
        path = _FOLDER[0] / f"{key}.program"
        try:
            blob = path.read_bytes()
        except OSError:
            return None
        try:
            from jax.experimental import serialize_executable

            _lapack_ready()
            payload, in_tree, out_tree, template = pickle.loads(blob)
            compiled = serialize_executable.deserialize_and_load(payload, in_tree, out_tree)
        except Exception:  # noqa: BLE001 - a damaged or foreign file: compile again
            path.unlink(missing_ok=True)
            return None
        try:
            os.utime(path)  # the eviction removes the least recently used
        except OSError:
            pass
        _MEMORY[key] = (compiled, template)
        return compiled, template

    def _compile(self, key, dynamic, build):
        out_template = []

        def flat(*dyn_leaves):
            args, kwargs = build(list(dyn_leaves))
            out = self._fun(*args, **kwargs)
            arrays, static = eqx.partition(out, eqx.is_array)
            leaves, tree = jax.tree.flatten(arrays)
            slots = jax.tree.unflatten(tree, [_Slot(i) for i in range(len(leaves))])
            out_template.append(eqx.combine(slots, static, is_leaf=_is_slot))
            return leaves

        from jax.experimental import serialize_executable

        # An executable loaded from JAX's persistent cache does not serialise whole on XLA:CPU
        # (jaxlib 0.10: its fused functions are missing when the copy is loaded, "Function
        # ... not found"). So this program has a name of its own (its key) and is kept out of
        # JAX's cache; should JAX's cache still give it (written by another tool), it runs but
        # is not written.
        flat.__name__ = flat.__qualname__ = f"{self._fun.__name__}_{key[:12]}"
        lowered = jax.jit(flat).lower(*dynamic)  # (tracing may run small programs of its own)
        hits = _cache_hits()
        minimum = jax.config.jax_persistent_cache_min_compile_time_secs
        jax.config.update("jax_persistent_cache_min_compile_time_secs", float("inf"))
        try:
            compiled = lowered.compile()
        finally:
            jax.config.update("jax_persistent_cache_min_compile_time_secs", minimum)
        template = out_template[0]
        _MEMORY[key] = (compiled, template)  # run from memory, whether written or not
        if _cache_hits() != hits:
            return compiled, template
        try:
            payload, in_tree, out_tree = serialize_executable.serialize(compiled)
            blob = pickle.dumps((payload, in_tree, out_tree, template))
            pickle.loads(blob)  # the template must come back (every class importable)
        except Exception:  # noqa: BLE001 - a host callback, closed-over constants, ...
            return compiled, template
        _write(_FOLDER[0], key, blob)
        return compiled, template


_HITS = [0]


def _count_hit(event: str, **kwargs) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _HITS[0] += 1


@functools.lru_cache(maxsize=1)
def _listening() -> None:
    jax.monitoring.register_event_listener(_count_hit)


def _cache_hits() -> int:
    """How many programs JAX's persistent cache has given this process so far."""
    _listening()
    return _HITS[0]


@functools.lru_cache(maxsize=1)
def _lapack_ready() -> None:
    """Give jaxlib's CPU LAPACK kernels their function pointers (SciPy's ``cython_lapack``).

    jaxlib sets them when a program with a factorisation is lowered; a program loaded here is
    never lowered in this process, and its first factorisation would call a null pointer (a
    segmentation fault). jaxlib 0.9's ``prepare_lapack_call`` does it (and returns a kernel
    name, unused here); without it (another jaxlib layout) nothing is loaded from disk.
    """
    from jaxlib import lapack

    lapack.prepare_lapack_call("geqrf_ffi", np.dtype(np.float64))


def _is_slot(leaf) -> bool:
    return isinstance(leaf, _Slot)


def _write(folder: Path, key: str, blob: bytes) -> None:
    """Write one program atomically; remove the oldest beyond ``_MAX_FILES``."""
    try:
        tmp = folder / f".{key}.{os.getpid()}.tmp"
        tmp.write_bytes(blob)
        os.replace(tmp, folder / f"{key}.program")
        files = sorted(folder.glob("*.program"), key=lambda p: p.stat().st_mtime_ns)
        for old in files[:-_MAX_FILES]:
            old.unlink(missing_ok=True)
    except OSError:  # a full or read-only disk: the program still runs
        return


class _Store:
    """The store :func:`enable` installs in ``sindyjax._jit``."""

    def program(self, declared: _jit.Declared) -> _Program:
        return _Program(declared)


_STORE = _Store()
