"""The learned heuristic at eval time: map -> features -> CNN -> heuristic map (in cells).

The CNN runs on one of :data:`BACKENDS` (``--cnn-backend``): ``eager`` is plain float32 torch, the
baseline; ``bf16`` runs it under bfloat16 autocast (AMX / AVX512-BF16 on this CPU, tensor cores on
CUDA); ``compile`` and ``compile-bf16`` are the same through ``torch.compile`` (inductor), run on the model's
:func:`~tkheur.learning.model.inference_form`: BatchNorm folded into the convolutions in float32, and the
single-channel output convolution as a matrix product plus shifted sums (it took about a quarter
of compile-bf16's time as a oneDNN convolution). It matches eager to float32 rounding. They compile
with Inductor's ``freezing`` on (weights as constants: each convolution and its LeakyReLU become one
prepacked oneDNN call), after the fold: with no BatchNorm left for freezing to fold, its heuristics are
the unfrozen graph's to float32 rounding, and under bfloat16 to bfloat16's (tests/test_learning.py).
Letting freezing fold BatchNorm
itself is what failed: on torch 2.13, under bfloat16, that returned heuristics off by 57-108 cells
for shipped models, where the fold done here in float32 stays within bfloat16's rounding.
``aot`` and ``aot-bf16`` run the same inference form compiled ahead of time by AOTInductor (one
C++ package per input shape, built in memory on its first call), called with no Python wrapper
and no guard checks; aot-bf16 is the fastest backend in ``python -m eval.bench --backends``
(docs/planning.md).
``onnx`` exports the model to ONNX (in memory, height and width dynamic) and runs it with ONNX
Runtime's CPU provider, float32; it needs the optional ``onnx`` extra (``pip install -e .[onnx]``).
``onnx-int8`` is the same model after ONNX Runtime's static int8 quantization (QDQ, per-channel
weights, unsigned activations; the last convolution, which writes the heuristic, stays float32),
calibrated on the features of ``INT8_CALIBRATION_MAPS`` seeded generated maps of the model's
environment, so it needs no data. It is a measured candidate, not a recommendation (docs/planning.md).
Every backend warms up on a new input shape before it is timed: compilation and first-call set-up
never count as inference.
"""

import os
import time
from pathlib import Path
from typing import List, NamedTuple, Sequence

import numpy as np
import torch

from tkheur.core.errors import FieldError
from tkheur.core.progress import LOG
from tkheur.grid.maps import parse_envs
from tkheur.learning.checkpoint import build_model, load_checkpoint_digest
from tkheur.learning.config import cpu_has_bf16
from tkheur.learning.features import canvas_shape, centred_features, centred_features_of_one_map
from tkheur.learning.model import inference_form, size_multiple


class Timing(NamedTuple):
    """Milliseconds spent on the features and on the CNN for one map."""

    features_ms: float
    cnn_ms: float


BACKENDS = ("eager", "bf16", "compile", "compile-bf16", "aot", "aot-bf16", "onnx", "onnx-int8")
INT8_CALIBRATION_MAPS = 16
AUTO = "auto"
DEFAULT_BACKEND = AUTO
"""``auto``: the backend recorded in a shipped model (``shipped.cnn_backend``, chosen when it
shipped), else ``AUTO_FALLBACK``. Shipping picks the fastest backend whose learned-greedy search
cost on the validation split stays within ``BACKEND_TOLERANCE`` of eager's: ``BF16_CANDIDATE``
(``aot-bf16``) when it does, else ``compile`` (float32). Models shipped before ``aot-bf16`` record
``compile-bf16``, which still runs. The choice is per model: bfloat16 moved one 500-step model's
search cost by +2.5% and a later one by -0.5% (docs/planning.md, "Inference backends")."""
BF16_CANDIDATE = "aot-bf16"
"""The bfloat16 backend shipping measures against eager for ``auto`` (the fastest in
``python -m eval.bench --backends``)."""
AUTO_FALLBACK = "compile"
"""Where a checkpoint records no choice (a training run's model.pt): compile, float32, which
matches eager to float32 rounding (the same search cost for forest-sparse in
``python -m eval.bench --backends``)."""
EXACT_CANDIDATES = ("compile", "aot")
"""The float32 backends (both match eager to float32 rounding) that a ship times when bfloat16 moves the
search cost too far: the faster one on this model runs under ``auto`` (``tkheur.zoo.backend.time_exact``;
the timings are in the model's card)."""
BACKEND_TOLERANCE = 0.01
"""A faster backend is chosen only while its mean search cost is at most this much above eager's."""


def resolve_backend(backend: str, ckpt: dict, device: str = "cpu") -> str:
    """The concrete backend for ``backend``: ``auto`` reads the checkpoint's shipped choice, and on a
    CPU without native bfloat16 (:func:`tkheur.learning.config.cpu_has_bf16`) takes its float32 form
    (``aot-bf16`` -> ``aot``): there bfloat16 is emulated, about 20x slower than float32 on an AVX2
    CPU (``python -m eval.bench --backends``), and float32 reads eager's search cost, the reference."""
    if backend != AUTO:
        return backend
    choice = recorded_backend(ckpt)
    if choice.endswith("bf16") and torch.device(device).type == "cpu" and not cpu_has_bf16():
        return FLOAT32_FORM[choice]
    return choice


def recorded_backend(ckpt: dict) -> str:
    """The backend a checkpoint records (chosen when it shipped), else ``AUTO_FALLBACK``."""
    choice = (ckpt.get("shipped") or {}).get("cnn_backend")
    return choice if choice in BACKENDS else AUTO_FALLBACK


FLOAT32_FORM = {"bf16": "eager", "compile-bf16": "compile", "aot-bf16": "aot"}
"""Each bfloat16 backend's float32 counterpart, for ``auto`` on a CPU without native bfloat16."""


def make_forward(model: torch.nn.Module, backend: str, device: torch.device, calibration=None, model_key=None):
    """``f(x (B, 3, S_r, S_c)) -> (B, S_r, S_c)`` float32 for ``backend`` (see :data:`BACKENDS`).

    ``calibration``: for ``onnx-int8``, a callable returning the float32 (1, 3, S_r, S_c) feature
    images to calibrate the activation ranges on. ``model_key``: the weights' digest, under which the
    ``aot`` backends keep their packages on disk (:func:`aot_forward`)."""
    if backend not in BACKENDS:
        raise FieldError("backend", f"unknown backend {backend!r}; choose from {AUTO}, {', '.join(BACKENDS)}")
    if backend.startswith("onnx"):
        return _onnx_forward(model, device, calibration if backend == "onnx-int8" else None)
    bf16 = backend.endswith("bf16")
    if backend.startswith(("compile", "aot")):  # the inference form (BatchNorm folded, the output conv as taps)
        net = inference_form(model).to(device).to(memory_format=torch.channels_last)
        # compiled just in time (torch.compile), or ahead of time per input shape (AOTInductor)
        if backend.startswith("compile"):
            return compiled_forward(net, device, bf16)
        return aot_forward(net, device, bf16, model_key=model_key)
    return _Autocast(model, device.type, bf16)


def compiled_forward(net: torch.nn.Module, device: torch.device, bf16: bool, freezing: bool = True):
    """``f(x) -> net(x).float()`` through ``torch.compile`` (inductor), under bfloat16 autocast with
    ``bf16``, and with Inductor's ``freezing`` with ``freezing``: it is set while each call runs, since
    every new input shape compiles on its first call. Call it under ``torch.inference_mode()`` or
    ``torch.no_grad()``, as freezing needs."""
    import torch._inductor.config as inductor_config

    compiled = torch.compile(net)

    def forward(x):
        with (
            inductor_config.patch(freezing=freezing),
            torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=bf16),
        ):
            return compiled(x).float()

    return forward


class _Autocast(torch.nn.Module):
    """``net(x).float()`` under bfloat16 autocast with ``bf16``: the eager backends, and the graph
    ``aot_forward`` exports."""

    def __init__(self, net: torch.nn.Module, device_type: str, bf16: bool):
        super().__init__()
        self.net, self.device_type, self.bf16 = net, device_type, bf16

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(device_type=self.device_type, dtype=torch.bfloat16, enabled=self.bf16):
            return self.net(x).float()


CACHE_ENV = "TKHEUR_CACHE"
"""The folder of tkheur's caches (default ``~/.cache/tkheur``): compiled AOT packages live in ``aot/``."""
AOT_CACHE_VERSION = 1
"""Part of every AOT package's cache key: a change of how packages are built bumps it."""


def aot_cache_dir() -> Path:
    """Where compiled AOT packages are kept: ``$TKHEUR_CACHE/aot``, else ``~/.cache/tkheur/aot``."""
    return Path(os.path.expanduser(os.environ.get(CACHE_ENV) or "~/.cache/tkheur")) / "aot"


def aot_cache_path(model_key: str, shape, dtype, bf16: bool, device="cpu") -> Path:
    """The package file of one model (``model_key``: its weights' digest) for one input shape: the key
    also covers bfloat16, the device, torch's version, the CPU's instruction set and
    :data:`AOT_CACHE_VERSION`."""
    import hashlib
    import platform

    parts = [model_key, str(tuple(shape)), str(dtype), str(bf16), str(device), torch.__version__, platform.machine(),
             torch.backends.cpu.get_cpu_capability(), str(AOT_CACHE_VERSION)]  # fmt: skip
    return aot_cache_dir() / (hashlib.sha256("|".join(parts).encode()).hexdigest()[:32] + ".pt2")


def aot_forward(net: torch.nn.Module, device: torch.device, bf16: bool, model_key=None, say=LOG.info):
    """``f(x) -> net(x).float()`` compiled ahead of time by AOTInductor: on the first call with a new
    input shape, ``net`` (under bfloat16 autocast with ``bf16``) is exported with ``torch.export``
    for that shape, compiled by Inductor with its weights frozen into a C++ package (in memory), and
    loaded; later calls of that shape run the package, with no Python wrapper and no guard checks
    between the kernels. The kernels are Inductor's, as in ``compiled_forward``, and the heuristics
    agree with it to float32 rounding, or under bfloat16 to bfloat16's (tests/test_learning.py). A new
    shape takes seconds to build, which ``LearnedHeuristic.warm_up`` keeps out of every timing. With a
    ``model_key`` (the weights' digest) each package is also written to :func:`aot_cache_dir` and read
    from there by later processes, so a model compiles once per machine and shape; ``say`` reports each
    build. Call it under ``torch.inference_mode()`` or ``torch.no_grad()``."""
    import io

    wrapped = _Autocast(net.eval(), device.type, bf16)
    packages = {}  # (shape, dtype) -> the loaded package

    def forward(x):
        x = x.contiguous(memory_format=torch.channels_last)  # the layout the package was built for
        key = (tuple(x.shape), x.dtype)
        run = packages.get(key)
        if run is None:
            cached = aot_cache_path(model_key, x.shape, x.dtype, bf16, device) if model_key else None
            if cached is not None and cached.exists():
                run = packages[key] = torch._inductor.aoti_load_package(str(cached))
                return run(x)
            t0 = time.perf_counter()
            say(f"aot: compiling the CNN for input {tuple(x.shape)} ({'bfloat16' if bf16 else 'float32'}); "
                + (f"kept in {cached.parent} for later runs" if cached is not None else "in memory only"))  # fmt: skip
            with torch.no_grad():
                exported = torch.export.export(wrapped, (x,))
            if cached is None:
                buf = io.BytesIO()
                torch._inductor.aoti_compile_and_package(exported, package_path=buf, inductor_configs=FREEZE)
                buf.seek(0)
                run = packages[key] = torch._inductor.aoti_load_package(buf)
            else:
                run = packages[key] = _build_cached(exported, cached)
            say(f"aot: compiled in {time.perf_counter() - t0:.1f} s")
        return run(x)

    return forward


FREEZE = {"freezing": True}
"""Inductor's setting for every compiled inference form: the weights become constants."""


def _build_cached(exported, path: Path):
    """Compile ``exported`` into the package file ``path`` (a temporary name, then a rename: a crash
    or a process beside this one never leaves a torn package) and load it."""
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".pt2", dir=path.parent)
    os.close(fd)
    try:
        torch._inductor.aoti_compile_and_package(exported, package_path=tmp, inductor_configs=FREEZE)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return torch._inductor.aoti_load_package(str(path))


def _onnx_forward(model: torch.nn.Module, device: torch.device, calibration=None):
    """The ``onnx`` backend: the model exported to ONNX in memory and run by ONNX Runtime (CPU);
    with ``calibration``, quantized to int8 first (``onnx-int8``)."""
    import io

    try:
        import onnxruntime as ort
    except ImportError:
        raise FieldError("backend", "onnx needs onnxruntime; pip install -e .[onnx]") from None
    if device.type != "cpu":
        raise FieldError("backend", "onnx runs on the CPU; use device cpu", "device")
    buf = io.BytesIO()
    x = torch.zeros(1, 3, 224, 224)
    model.eval()
    with torch.inference_mode():
        torch.onnx.export(
            model,
            (x,),
            buf,
            input_names=["x"],
            output_names=["y"],
            dynamo=False,
            opset_version=17,
            dynamic_axes={"x": {0: "B", 2: "H", 3: "W"}, "y": {0: "B", 1: "H", 2: "W"}},
        )
    graph = buf.getvalue()
    if calibration is not None:
        graph = _quantize_int8(graph, calibration())
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = torch.get_num_threads()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(graph, opts, providers=["CPUExecutionProvider"])

    def forward(x):
        y = sess.run(None, {"x": np.ascontiguousarray(x.detach().cpu().float().numpy())})[0]
        return torch.from_numpy(y)

    return forward


def _quantize_int8(graph: bytes, inputs: List[np.ndarray]) -> bytes:
    """ONNX Runtime static int8 quantization of an exported model (see the module docstring)."""
    import os
    import tempfile

    import onnx
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter([{"x": np.ascontiguousarray(x, np.float32)} for x in inputs])

        def get_next(self):
            return next(self.it, None)

    convs = [n.name for n in onnx.load_from_string(graph).graph.node if n.op_type in ("Conv", "ConvTranspose")]
    with tempfile.TemporaryDirectory() as tmp:  # quantize_static reads and writes files
        src, dst = os.path.join(tmp, "fp32.onnx"), os.path.join(tmp, "int8.onnx")
        with open(src, "wb") as f:
            f.write(graph)
        quantize_static(
            src,
            dst,
            Reader(),
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            per_channel=True,
            nodes_to_exclude=convs[-1:],
        )
        with open(dst, "rb") as f:
            return f.read()


class LearnedHeuristic:
    """A trained model, rebuilt from its checkpoint alone, as a heuristic provider.

    ``h, timing = provider(free, start, goal)`` gives a float64 (H, W) heuristic in cells. Maps of
    any size work: the canvas is the map padded (with obstacles) to a multiple of 8 (16 for the
    ``fast`` network), at least 224.
    """

    def __init__(self, path, device: str = "cpu", backend: str = DEFAULT_BACKEND):
        """``path``: a checkpoint file, or a checkpoint dict already in memory (``model``,
        ``model_config``, ``config``, ``step``), e.g. of an untrained model for a benchmark."""
        in_memory = isinstance(path, dict)
        self.path = "<in memory>" if in_memory else str(path)
        ckpt, digest = (path, None) if in_memory else load_checkpoint_digest(path)
        self.config = dict(ckpt["config"])
        self.step = int(ckpt["step"])
        self.metrics = dict(ckpt.get("metrics") or {})
        self.device = torch.device(device)
        self.model = build_model(ckpt, self.path).to(self.device).to(memory_format=torch.channels_last)
        self.scale = float(self.config.get("target_scale", 100.0))
        self.canvas_min = int(self.config.get("canvas", 224))
        self.multiple = size_multiple(self.model.cfg)  # the canvas's sides are multiples of this
        self.target = str(self.config.get("target", "sparse"))
        self.size = str(self.config.get("model_size", "paper"))  # paper, or small (a student)
        self.env = str(self.config.get("env", ""))
        try:  # the environments it was trained on (several for a multi-environment model)
            self.envs = parse_envs(self.env, families=True)
        except ValueError:
            self.envs = []
        self.backend = resolve_backend(backend, ckpt, device)  # concrete: auto resolved
        self._forward = make_forward(
            self.model, self.backend, self.device, calibration=self._calibration_inputs, model_key=digest
        )
        self._warm = set()  # input shapes already run once (compiled, caches set up)

    def _calibration_inputs(self) -> List[np.ndarray]:
        """Feature images of ``INT8_CALIBRATION_MAPS`` seeded generated maps of the model's (first)
        environment with the protocol's query: what ``onnx-int8`` calibrates on."""
        from tkheur.grid.generators import generate_maps
        from tkheur.grid.maps import ENVS, default_query

        env = self.envs[0] if self.envs else ENVS[0]
        out = []
        for m in generate_maps(env, INT8_CALIBRATION_MAPS, seed=1):
            canvas = canvas_shape(m.shape, self.canvas_min, self.multiple)
            out.append(centred_features(m[None], [default_query(env, m.shape)[1]], canvas)[0])
        return out

    def warm_up(self, shape) -> None:
        """Run the CNN once on an input of ``shape`` (B, 3, S_r, S_c) unless done: compilation and
        first-call set-up happen here, outside every timing."""
        shape = tuple(int(v) for v in shape)
        if shape in self._warm:
            return
        x = torch.zeros(shape).to(self.device).to(memory_format=torch.channels_last)
        with torch.inference_mode():
            for _ in range(2):
                self._forward(x)
        self._warm.add(shape)

    @torch.inference_mode()
    def cnn(self, x: torch.Tensor) -> torch.Tensor:
        """The CNN alone under this heuristic's backend: feature images (B, 3, S_r, S_c) on its device
        -> (B, S_r, S_c) float32, in target units."""
        return self._forward(x)

    def __call__(self, free: np.ndarray, start, goal):
        """The heuristic of one map, float64 (H, W) in cells, and its :class:`Timing`."""
        hs, timing = self.batch(free[None], [goal])
        return hs[0], timing

    @torch.inference_mode()
    def batch(self, free: np.ndarray, goals: Sequence) -> tuple:
        """Heuristics of B maps of one size (bool (B, H, W)) to their ``goals`` ((B, 2)) in one CNN
        call: (list of B float64 (H, W) in cells, :class:`Timing` of the whole batch). One map (bool
        (H, W)) with B goals shares its obstacle features between the goals (the same values)."""
        free = np.asarray(free, bool)
        one_map = free.ndim == 2
        if not (one_map or (free.ndim == 3 and len(goals) == free.shape[0])):
            raise ValueError(
                f"batch: expected maps (B, H, W) and B goals, or one map (H, W), got {free.shape} and "
                f"{len(goals)} goals"
            )
        B, (H, W) = len(goals), free.shape[-2:]
        canvas = canvas_shape((H, W), self.canvas_min, self.multiple)
        self.warm_up((B, 3, *canvas))
        t0 = time.perf_counter()
        make = centred_features_of_one_map if one_map else centred_features
        x, off = make(free, goals, canvas)  # (B, 3, S_r, S_c), (B, 2)
        t1 = time.perf_counter()
        xt = torch.from_numpy(x).to(self.device).to(memory_format=torch.channels_last)
        y = self._forward(xt)  # (B, S_r, S_c) float32
        r0, c0 = off[0]
        h = y[:, r0 : r0 + H, c0 : c0 + W].to(torch.float64).cpu().numpy() * self.scale
        t2 = time.perf_counter()
        out: List[np.ndarray] = [np.ascontiguousarray(h[b]) for b in range(B)]
        return out, Timing((t1 - t0) * 1e3, (t2 - t1) * 1e3)


class BatchPlan(NamedTuple):
    """The plans of many queries: one SearchResult per query, in order, and the stage times of the whole
    batch in ms (features and CNN of every batched call, then every search)."""

    results: list
    features_ms: float
    cnn_ms: float
    search_ms: float


def plan_batch(free: np.ndarray, queries: Sequence, heuristic, batch_size: int = 8, **search) -> BatchPlan:
    """Learned-greedy for many queries: ``queries`` [(start, goal)] on one map ``free`` (H, W), or one
    query per map of ``free`` (B, H, W). The CNN of ``heuristic`` (a :class:`LearnedHeuristic`) runs on
    ``batch_size`` queries at a time; each search then runs in turn on work arrays kept for the map size
    (``tkheur.grid.planning.SearchBuffers``). ``search``: ``run_search``'s options (``max_expansions``,
    ``corner_cutting``, ``reopen``).

    Whether a batch saves time depends on whether its activations stay in cache: on a 2-core CPU the
    fast student's time per query fell at batches of 8 and 32, while the paper's network, whose layers
    run at full resolution, read faster at 8 in one sitting and slower in another; batches of 32
    outgrew the cache. ``python -m eval.bench --rapid``'s batch lines print batches of 1, 8 and 32 for
    every shipped network (docs/planning.md, "Batches")."""
    from tkheur.grid.planning import MODE_GREEDY, SearchBuffers, run_search

    free = np.asarray(free, bool)
    maps = free if free.ndim == 3 else np.broadcast_to(free, (len(queries),) + free.shape)
    if len(maps) != len(queries):
        raise ValueError(f"queries: {len(queries)} queries for {len(maps)} maps")
    if batch_size < 1:
        raise ValueError(f"batch_size: must be >= 1, got {batch_size}")
    from tkheur.grid.checks import as_free_cell

    queries = [(as_free_cell(s, m, "start"), as_free_cell(g, m, "goal")) for m, (s, g) in zip(maps, queries)]
    buffers = SearchBuffers(maps[0].size)
    results, f_ms, c_ms, s_ms = [], 0.0, 0.0, 0.0
    for i in range(0, len(queries), batch_size):
        chunk = queries[i : i + batch_size]
        which = free if free.ndim == 2 else maps[i : i + len(chunk)]  # one map: its features computed once
        hs, timing = heuristic.batch(which, [g for _, g in chunk])
        f_ms, c_ms = f_ms + timing.features_ms, c_ms + timing.cnn_ms
        t0 = time.perf_counter()
        for m, h, (s, g) in zip(maps[i : i + len(chunk)], hs, chunk):
            results.append(run_search(m, tuple(s), tuple(g), MODE_GREEDY, h, buffers=buffers, **search))
        s_ms += (time.perf_counter() - t0) * 1e3
    return BatchPlan(results, f_ms, c_ms, s_ms)
