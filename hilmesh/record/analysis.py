"""How far a hardware response is from its reference: bias, RMS, bias-removed RMS (thesis 5.2).

The thesis compares the pack voltage of the hardware run with a reference run and reports, e.g.,
"with a 2.21 V bias in pack V_OC removed, the root mean square error for the cycle is 1.063 V,
which is 0.3% of initial V_OC of 372.5 V" (errata: values to reproduce). Here `bias` is the mean
difference, `rms_unbiased` the RMS of the difference minus that mean, `pct_of_scale` that RMS as
a percentage of the signal's scale (the prototype rating's range or nominal value, see
`hilmesh.record.scales`) and `pct_of_initial` as one of the reference's value at the first
compared step, only where that value is not near zero. Traces are lined up by step k, never by
time, so a late or re-timed message cannot shift the comparison.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import zenoh

from hilmesh.errors import HilmeshError
from hilmesh.mesh.vocab import Source
from hilmesh.record.columns import Column, read_columns
from hilmesh.record.reader import open_log
from hilmesh.record.runinfo import from_model_outputs
from hilmesh.record.scales import Scale, initial_is_near_zero, log_scale


class AnalysisError(HilmeshError):
    """The traces asked for are not in the log, or have no step in common."""


@dataclass(frozen=True)
class Comparison:
    """Differences test - reference over the `n` steps both traces have."""

    bias: float
    rms: float
    rms_unbiased: float
    max_abs: float
    pct_of_initial: float
    n: int
    initial: float = math.nan
    scale: float = math.nan  # the signal's scale, in its unit (NaN: unknown)
    scale_of: str = ""  # what the scale is, in words
    pct_of_scale: float = math.nan

    def to_dict(self) -> dict[str, float | int | str | None]:
        """JSON-ready: a value that does not exist (NaN) is null."""
        return {
            k: None if isinstance(v, float) and not math.isfinite(v) else v
            for k, v in asdict(self).items()
        }


def align(
    k_test: Sequence[int] | np.ndarray,
    y_test: Sequence[float] | np.ndarray,
    k_ref: Sequence[int] | np.ndarray,
    y_ref: Sequence[float] | np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps present (with a finite value) in both traces, ascending, and the two values there.

    A step seen twice keeps its first value: that is the one the other side acted on.
    """
    kt, yt = _checked(k_test, y_test, "test")
    kr, yr = _checked(k_ref, y_ref, "reference")
    k, it, ir = align_index(kt, np.isfinite(yt), kr, np.isfinite(yr))
    return k, yt[it], yr[ir]


def _checked(k: object, y: object, what: str) -> tuple[np.ndarray, np.ndarray]:
    ka = np.asarray(k)
    ya = np.asarray(y, dtype=np.float64)
    if ka.shape != ya.shape or ka.ndim != 1:
        raise AnalysisError(
            f"{what}: k and y must be 1-D and of equal length ({ka.shape}, {ya.shape})"
        )
    if ka.size and not np.issubdtype(ka.dtype, np.integer):
        raise AnalysisError(f"{what}: step k must be integers, got {ka.dtype}")
    return ka.astype(np.int64, copy=False), ya


def align_index(
    k_test: np.ndarray, valid_test: np.ndarray, k_ref: np.ndarray, valid_ref: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(k, i_test, i_ref): the steps k >= 0 valid in both traces, ascending, and the index of
    each one's first valid occurrence in either trace."""
    st = np.flatnonzero(valid_test & (k_test >= 0))
    sr = np.flatnonzero(valid_ref & (k_ref >= 0))
    none = np.zeros(0, np.int64)
    if len(st) == 0 or len(sr) == 0:
        return none, none, none
    kt, kr = k_test[st], k_ref[sr]
    lo, hi = max(int(kt.min()), int(kr.min())), min(int(kt.max()), int(kr.max()))
    if hi < lo:
        return none, none, none
    if hi - lo < 4 * (len(st) + len(sr)) + 4096:  # steps are dense: direct tables, no sorting
        pt, pr = _first_positions(kt, st, lo, hi), _first_positions(kr, sr, lo, hi)
        both = np.flatnonzero((pt >= 0) & (pr >= 0))
        return both + lo, pt[both], pr[both]
    ut, ft = np.unique(kt, return_index=True)  # sparse steps: sort
    ur, fr = np.unique(kr, return_index=True)
    k, it, ir = np.intersect1d(ut, ur, assume_unique=True, return_indices=True)
    return k, st[ft[it]], sr[fr[ir]]


def _first_positions(k: np.ndarray, index: np.ndarray, lo: int, hi: int) -> np.ndarray:
    inside = (k >= lo) & (k <= hi)
    k, index = k[inside], index[inside]
    if len(k) > 1 and not (np.diff(k) > 0).all():  # repeats or disorder: first occurrence of each
        k, first = np.unique(k, return_index=True)
        index = index[first]
    pos = np.full(hi - lo + 1, -1, np.int64)
    pos[k - lo] = index
    return pos


def compare(
    k_test: Sequence[int] | np.ndarray,
    y_test: Sequence[float] | np.ndarray,
    k_ref: Sequence[int] | np.ndarray,
    y_ref: Sequence[float] | np.ndarray,
    scale: Scale | None = None,
) -> Comparison:
    """Bias, RMS, bias-removed RMS, max |difference|, and that RMS as % of the signal's `scale`
    and of the reference's initial value (NaN when the initial value is near zero against the
    scale, or without a scale against the reference's largest |value|)."""
    _k, yt, yr = align(k_test, y_test, k_ref, y_ref)
    if len(yt) == 0:
        raise AnalysisError("the test and reference traces have no step k in common")
    diff = yt - yr
    bias = float(np.mean(diff))
    rms = float(np.sqrt(np.mean(diff * diff)))
    centred = diff - bias
    rms_unbiased = float(np.sqrt(np.mean(centred * centred)))
    initial = float(yr[0])
    size = scale.value if scale is not None else float(np.max(np.abs(yr)))
    near_zero = initial_is_near_zero(initial, size)
    pct = math.nan if near_zero else 100.0 * rms_unbiased / abs(initial)
    return Comparison(
        bias,
        rms,
        rms_unbiased,
        float(np.max(np.abs(diff))),
        pct,
        len(diff),
        initial,
        scale.value if scale is not None else math.nan,
        scale.words if scale is not None else "",
        100.0 * rms_unbiased / scale.value if scale is not None else math.nan,
    )


# -- traces out of logs ----------------------------------------------------------------------------
@dataclass(frozen=True)
class TraceSpec:
    """Which trace: a key expression, a signal, optionally only messages with `src == source`,
    optionally from another file."""

    key: str
    signal: str
    source: str | None = None
    path: Path | None = None

    def label(self) -> str:
        where = f"{self.path.name}:" if self.path is not None else ""
        src = f"[src={self.source}]" if self.source else ""
        return f"{where}{self.key}{src}.{self.signal}"


@dataclass
class Trace:
    label: str
    topic: str
    k: np.ndarray
    t: np.ndarray
    y: np.ndarray
    file: Path | None = None  # the log it came from (plots read its metadata)
    source: str | None = None  # only messages with this src


def matching_topics(topics: Sequence[str], key: str) -> list[str]:
    try:
        expr = zenoh.KeyExpr(key)
    except zenoh.ZError as exc:
        raise AnalysisError(f"{key!r} is not a valid key expression: {exc}") from None
    return [t for t in topics if expr.includes(zenoh.KeyExpr(t))]


def load_traces(path: str | Path, specs: Sequence[TraceSpec]) -> list[Trace]:
    """The traces `specs` name; each file is read once for all the channels asked of it."""
    default = Path(path)
    topic_of: list[str] = []
    wanted: dict[Path, set[str]] = {}
    names: dict[Path, dict[str, set[str]]] = {}
    for spec in specs:
        file = spec.path or default
        topics = [c.topic for c in open_log(file).channels().values()]
        found = matching_topics(topics, spec.key)
        if not found:
            raise AnalysisError(f"{file}: no channel matches {spec.key!r}")
        if len(found) > 1:
            raise AnalysisError(
                f"{file}: {spec.key!r} matches several channels: {', '.join(found)}"
            )
        topic_of.append(found[0])
        wanted.setdefault(file, set()).add(found[0])
        names.setdefault(file, {}).setdefault(found[0], set()).add(spec.signal)
    columns = {
        file: read_columns(file, topics, times=False, signals=names[file])
        for file, topics in wanted.items()
    }
    return [
        _trace(spec.path or default, columns[spec.path or default][topic], spec)
        for spec, topic in zip(specs, topic_of, strict=True)
    ]


def load_trace(path: str | Path, spec: TraceSpec) -> Trace:
    """The trace `spec` names in the log at `spec.path` (or `path`)."""
    return load_traces(path, [spec])[0]


def _trace(file: Path, column: Column, spec: TraceSpec) -> Trace:
    topic = column.topic
    if spec.signal not in column.signals:
        have = ", ".join(sorted(column.signals)) or "(none)"
        raise AnalysisError(f"{file}: {topic} has no signal {spec.signal!r} (has {have})")
    y = column.signals[spec.signal]
    if spec.source is not None:
        keep = column.where_source(spec.source)
        if not keep.any():
            have = ", ".join(column.sources) or "(none)"
            raise AnalysisError(
                f"{file}: no message on {topic} has src={spec.source!r} (has {have})"
            )
        y = np.where(keep, y, np.nan)  # other sources drop out of the alignment; k, t shared
    return Trace(spec.label(), topic, column.k, column.t, y, file, spec.source)


# -- bindings --------------------------------------------------------------------------------------
@dataclass
class BindingResult:
    binding: str
    signal: str
    test: Trace
    reference: Trace
    comparison: Comparison
    from_model: bool = False  # an output the hardware does not measure: the shadow model's

    def to_dict(self) -> dict[str, object]:
        return {
            "binding": self.binding,
            "signal": self.signal,
            "test": self.test.label,
            "reference": self.reference.label,
            "from_model": self.from_model,
            **self.comparison.to_dict(),
        }


Reference = Literal["model"] | Path


def bindings_in(path: str | Path) -> list[str]:
    """Bindings whose prototype-domain outputs (`sim/<binding>/out`) the log holds."""
    out = []
    for c in open_log(path).channels().values():
        parts = c.topic.split("/")
        if len(parts) == 5 and parts[0] == "hil" and parts[2] == "sim" and parts[4] == "out":
            out.append(parts[3])
    return sorted(set(out))


def _signals_of(path: Path, topic_key: str) -> list[str]:
    log = open_log(path)
    channels = list(log.channels().values())
    for c in channels:
        if c.topic in matching_topics([c.topic], topic_key) and c.metadata.get("signals"):
            return [s for s in c.metadata["signals"].split(",") if s]
    found = matching_topics([c.topic for c in channels], topic_key)
    if not found:
        return []
    return sorted(read_columns(path, found[:1], times=False)[found[0]].signals)


def binding_specs(
    path: str | Path,
    binding: str,
    reference: Reference = "model",
    signals: Sequence[str] | None = None,
    test_source: str | None = Source.HARDWARE,
) -> list[tuple[str, TraceSpec, TraceSpec]]:
    """(signal, test, reference) for each output signal of a binding.

    Test: `sim/<binding>/out` with `src == test_source`. Reference "model": the shadow model's
    outputs `sim/<binding>/model` (or, when absent, `out` messages with src "model");
    reference FILE: `sim/<binding>/out` of that log, whatever its rig is called.
    """
    path = Path(path)
    test_key = f"hil/*/sim/{binding}/out"
    topics = [c.topic for c in open_log(path).channels().values()]
    if not matching_topics(topics, test_key):
        known = ", ".join(bindings_in(path)) or "(none)"
        raise AnalysisError(f"{path}: no binding {binding!r} (bindings in the log: {known})")
    names = list(signals) if signals else _signals_of(path, test_key)
    out = []
    for signal in names:
        test = TraceSpec(test_key, signal, test_source)
        if reference == "model":
            model_key = f"hil/*/sim/{binding}/model"
            if matching_topics(topics, model_key):
                ref = TraceSpec(model_key, signal)
            else:
                ref = TraceSpec(test_key, signal, "model")
        else:
            ref = TraceSpec(test_key, signal, None, Path(reference))
        out.append((signal, test, ref))
    return out


def analyze(
    path: str | Path,
    bindings: Sequence[str] | None = None,
    reference: Reference = "model",
    signals: Sequence[str] | None = None,
    test_source: str | None = Source.HARDWARE,
) -> list[BindingResult]:
    """Compare every output signal of the bindings (all bindings of the log when None)."""
    path = Path(path)
    names = list(bindings) if bindings else bindings_in(path)
    if not names:
        raise AnalysisError(f"{path}: the log holds no sim/<binding>/out channel")
    plan = [
        (binding, signal, test, ref)
        for binding in names
        for signal, test, ref in binding_specs(path, binding, reference, signals, test_source)
    ]
    if not plan:
        raise AnalysisError(f"{path}: no output signal to compare for {', '.join(names)}")
    traces = load_traces(path, [spec for _b, _s, test, ref in plan for spec in (test, ref)])
    from_model = {b: from_model_outputs(path, b) for b in names}
    results = []
    for i, (binding, signal, _test, _ref) in enumerate(plan):
        test, ref = traces[2 * i], traces[2 * i + 1]
        scale = log_scale(path, binding, signal)
        results.append(_result(binding, signal, test, ref, scale, signal in from_model[binding]))
    return results


def compare_specs(
    path: str | Path, binding: str, signal: str, test_spec: TraceSpec, ref_spec: TraceSpec
) -> BindingResult:
    """Compare two traces named by hand (any key expressions, signals and sources)."""
    test, ref = load_traces(path, [test_spec, ref_spec])
    return _result(binding, signal, test, ref)


def _result(
    binding: str,
    signal: str,
    test: Trace,
    ref: Trace,
    scale: Scale | None = None,
    from_model: bool = False,
) -> BindingResult:
    try:
        comparison = compare(test.k, test.y, ref.k, ref.y, scale)
    except AnalysisError as exc:
        raise AnalysisError(f"{binding}.{signal}: {test.label} vs {ref.label}: {exc}") from None
    return BindingResult(binding, signal, test, ref, comparison, from_model)
