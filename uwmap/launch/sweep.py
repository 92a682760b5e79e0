"""``uwmap sweep``'s pure parts: the flags read, the grid expanded and named, each cell's
``--set`` overrides, the figures taken from a cell's metrics, the cooperation gain, the
aggregates over seeds and the markdown table.

Values in, values out: no processes, no files, no numpy (``cmd_sweep`` runs the cells,
``sweep_plots`` draws them).

The grid is the link settings x the strategies x the seeds, where the link settings are
the rates crossed with the loss models, plus one setting per outage at the mission's own
rate (and the mission's own loss). Every seed also runs the two references of the gain,
whatever strategies are asked: ``none``, and ``full`` on an unlimited link, both lossless
and without outages. The cooperation gain of a cell is, paired by seed,

    g = (E_none - E) / (E_none - E_full)

with E the mean position error: 0 is no better than no communication, 1 as good as
sending every image over a perfect link; None when a figure is missing or E_none = E_full.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from uwmap.common.errors import UsageError

DEFAULT_RATES = "4800,2400,1200,600,300"
DEFAULT_LOSS = "none,bernoulli:0.1,bernoulli:0.3,gilbert_elliott"
DEFAULT_STRATEGIES = "multi"
DEFAULT_SEEDS = "3"
OUTAGE_START_FRACTION = 0.4  # an outage without @START begins at 40% of the mission's steps
REFERENCES = ("none", "full")  # the gain's E_none and E_full, run once per seed
GAIN_EPSILON_PX = 1e-9  # E_none and E_full closer than this: no gain
MAX_RATE_BPS = 1e9  # as LinkConfig.rate_bps allows
LOSS_MODELS = ("none", "bernoulli", "gilbert_elliott")
LOSS_SYNTAX = "none, bernoulli:P or gilbert_elliott[:GOOD_TO_BAD:BAD_TO_GOOD:LOSS_BAD]"

# status of a cell in sweep.json
DONE = "done"  # ran in this sweep, metrics read
SKIPPED = "skipped"  # had its metrics.json from an earlier sweep into the same folder
FAILED = "failed"  # exited with an error, or left no readable metrics.json
INTERRUPTED = "interrupted"  # stopped by SIGINT/SIGTERM while running
PENDING = "pending"  # not started (the sweep was interrupted first)
FINISHED = (DONE, SKIPPED)


def number_text(value: float) -> str:
    """A number as short as it is exact: 4800, 0.1, 1e-05 (names and labels)."""
    value = float(value)
    if value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(value)


# --- the flags -------------------------------------------------------------------------


def _items(text: str, flag: str) -> list[str]:
    items = [item.strip() for item in str(text).split(",")]
    if not items or any(not item for item in items):
        raise UsageError(f"{flag} {text!r}: expected a comma-separated list without empty items")
    return items


def _unique(values: list, texts: list[str], flag: str) -> list:
    seen: dict = {}
    for value, text in zip(values, texts, strict=True):
        if value in seen:
            raise UsageError(f"{flag}: {text!r} is given twice (as {seen[value]!r})")
        seen[value] = text
    return values


def _float(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise UsageError(f"{what}: {text!r} is not a finite number")
    return value


def _probability(text: str, what: str) -> float:
    value = _float(text, what)
    if not 0.0 <= value <= 1.0:
        raise UsageError(f"{what}: {text!r} is not a probability in [0, 1]")
    return value


def parse_rates(text: str) -> list[float]:
    """``--rates 4800,2400``: bit/s per channel, each > 0 and at most 1e9, no repeats."""
    items = _items(text, "--rates")
    rates = []
    for item in items:
        rate = _float(item, "--rates")
        if not 0.0 < rate <= MAX_RATE_BPS:
            raise UsageError(f"--rates: {item!r} is not a rate in (0, {MAX_RATE_BPS:g}] bit/s")
        rates.append(rate)
    return _unique(rates, items, "--rates")


@dataclass(frozen=True)
class LossSpec:
    """One ``--loss`` item. Unset Gilbert-Elliott parameters are the mission's."""

    model: str
    probability: float | None = None  # bernoulli
    good_to_bad: float | None = None  # gilbert_elliott
    bad_to_good: float | None = None
    loss_bad: float | None = None

    @property
    def text(self) -> str:
        """As it is written on the command line."""
        if self.model == "bernoulli":
            return f"bernoulli:{number_text(self.probability)}"
        if self.model == "gilbert_elliott" and self.good_to_bad is not None:
            values = (self.good_to_bad, self.bad_to_good, self.loss_bad)
            return "gilbert_elliott:" + ":".join(number_text(v) for v in values)
        return self.model

    @property
    def token(self) -> str:
        """Its part of a cell's folder name."""
        if self.model == "bernoulli":
            return f"bern{number_text(self.probability)}"
        if self.model == "gilbert_elliott":
            if self.good_to_bad is None:
                return "ge"
            values = (self.good_to_bad, self.bad_to_good, self.loss_bad)
            return "ge" + "-".join(number_text(v) for v in values)
        return "lossless"

    def overrides(self) -> list[str]:
        """The ``--set`` items of this loss model."""
        sets = [f'link.loss.model="{self.model}"']
        if self.model == "bernoulli":
            sets.append(f"link.loss.probability={float(self.probability)!r}")
        elif self.model == "gilbert_elliott" and self.good_to_bad is not None:
            sets += [
                f"link.loss.good_to_bad={float(self.good_to_bad)!r}",
                f"link.loss.bad_to_good={float(self.bad_to_good)!r}",
                f"link.loss.loss_bad={float(self.loss_bad)!r}",
            ]
        return sets

    def applied_to(self, mission_loss: Mapping[str, Any]) -> dict[str, Any]:
        """The ``[link.loss]`` section a cell runs with, from the mission's."""
        loss = dict(mission_loss)
        loss["model"] = self.model
        for key in ("probability", "good_to_bad", "bad_to_good", "loss_bad"):
            value = getattr(self, key)
            if value is not None:
                loss[key] = value
        return loss


def parse_loss(text: str) -> LossSpec:
    """One loss model: ``none``, ``bernoulli:P``, ``gilbert_elliott`` (the mission's
    parameters) or ``gilbert_elliott:GOOD_TO_BAD:BAD_TO_GOOD:LOSS_BAD``."""
    model, *values = (part.strip() for part in text.split(":"))
    what = f"--loss {text!r}"
    if model == "none" and not values:
        return LossSpec("none")
    if model == "bernoulli" and len(values) == 1:
        return LossSpec("bernoulli", probability=_probability(values[0], what))
    if model == "gilbert_elliott" and not values:
        return LossSpec("gilbert_elliott")
    if model == "gilbert_elliott" and len(values) == 3:
        g2b, b2g, bad = (_probability(value, what) for value in values)
        return LossSpec("gilbert_elliott", good_to_bad=g2b, bad_to_good=b2g, loss_bad=bad)
    if model not in LOSS_MODELS:
        raise UsageError(f"{what}: unknown loss model {model!r}; expected {LOSS_SYNTAX}")
    raise UsageError(f"{what}: expected {LOSS_SYNTAX}")


def parse_losses(text: str) -> list[LossSpec]:
    """``--loss none,bernoulli:0.1``: the loss models, no repeats."""
    items = _items(text, "--loss")
    return _unique([parse_loss(item) for item in items], items, "--loss")


@dataclass(frozen=True)
class OutageSpec:
    """One ``--outage SECONDS[@START]``; ``start_s`` None: at 40% of the mission."""

    duration_s: float
    start_s: float | None = None


def parse_outage(text: str) -> OutageSpec:
    duration_text, at, start_text = str(text).partition("@")
    what = f"--outage {text!r}"
    duration = _float(duration_text.strip(), what)
    if duration <= 0:
        raise UsageError(f"{what}: the outage must last more than 0 s (SECONDS[@START])")
    if not at:
        return OutageSpec(duration)
    start = _float(start_text.strip(), what)
    if start < 0:
        raise UsageError(f"{what}: START must be at least 0 s (SECONDS[@START])")
    return OutageSpec(duration, start)


def parse_outages(texts: Iterable[str]) -> list[OutageSpec]:
    texts = list(texts)
    return _unique([parse_outage(text) for text in texts], texts, "--outage")


def parse_strategies(text: str, allowed: Sequence[str]) -> list[str]:
    """``--strategies multi,full``: names the mission model knows, no repeats."""
    items = _items(text, "--strategies")
    for item in items:
        if item not in allowed:
            raise UsageError(
                f"--strategies: unknown strategy {item!r}; allowed: {', '.join(allowed)}"
            )
    return _unique(items, items, "--strategies")


def parse_seeds(text: str) -> list[int]:
    """``--seeds N`` is seeds 0 to N-1; ``--seeds 4,7`` (a list) is those seeds."""
    text = str(text).strip()
    if "," not in text:
        try:
            count = int(text)
        except ValueError:
            raise UsageError(f"--seeds {text!r}: expected a count N or a list of seeds") from None
        if count < 1:
            raise UsageError(f"--seeds {text!r}: at least 1 seed")
        return list(range(count))
    items = _items(text, "--seeds")
    seeds = []
    for item in items:
        try:
            seed = int(item)
        except ValueError:
            raise UsageError(f"--seeds: {item!r} is not a whole number") from None
        if seed < 0:
            raise UsageError(f"--seeds: {item!r} is negative")
        seeds.append(seed)
    return _unique(seeds, items, "--seeds")


def parse_jobs(value: int | None, default: int) -> int:
    if value is None:
        return max(1, default)
    if value < 1:
        raise UsageError(f"--jobs {value}: at least 1")
    return value


# --- the grid --------------------------------------------------------------------------


@dataclass(frozen=True)
class MissionFacts:
    """What the grid needs of the mission (``from_mission``)."""

    name: str
    rate_bps: float
    robot_ids: tuple[int, ...]
    steps: int
    step_s: float
    loss: Mapping[str, Any]  # its [link.loss]
    outages: tuple[Mapping[str, Any], ...]  # its [[link.outages]]

    @classmethod
    def from_mission(cls, mission: Any, steps: int) -> MissionFacts:
        link = mission.link
        return cls(
            name=mission.name,
            rate_bps=float(link.rate_bps),
            robot_ids=tuple(mission.robot_ids),
            steps=int(steps),
            step_s=float(mission.clock.step_s),
            loss=link.loss.model_dump(),
            outages=tuple(o.model_dump(exclude_none=True) for o in link.outages),
        )

    @property
    def mission_s(self) -> float:
        return self.steps * self.step_s


@dataclass(frozen=True)
class Outage:
    """An outage as a cell runs it: the channel of ``robots``, silent from start to end."""

    robots: tuple[int, int]
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    @property
    def text(self) -> str:
        return (
            f"{number_text(self.duration_s)} s from {number_text(self.start_s)} s "
            f"(robots {self.robots[0]}-{self.robots[1]})"
        )

    def as_dict(self) -> dict[str, Any]:
        return {"robots": list(self.robots), "start_s": self.start_s, "end_s": self.end_s}


def resolve_outage(spec: OutageSpec, facts: MissionFacts) -> Outage:
    """The outage of the mission's first two robots' channel; by default it starts at 40%
    of the mission's steps."""
    if len(facts.robot_ids) < 2:
        raise UsageError("--outage: the mission has one robot, so no channel to silence")
    if spec.start_s is None:
        start = round(OUTAGE_START_FRACTION * facts.steps) * facts.step_s
    else:
        start = spec.start_s
    robots = (facts.robot_ids[0], facts.robot_ids[1])
    return Outage(robots, float(start), float(start + spec.duration_s))


def mean_loss_probability(loss: Mapping[str, Any]) -> float:
    """The long-run share of fragments a ``[link.loss]`` section loses: a Bernoulli
    probability, or Gilbert-Elliott's loss rates weighted by the chain's stationary state."""
    model = loss.get("model", "none")
    if model == "bernoulli":
        return float(loss.get("probability", 0.0))
    if model == "gilbert_elliott":
        g2b, b2g = float(loss.get("good_to_bad", 0.0)), float(loss.get("bad_to_good", 0.0))
        good, bad = float(loss.get("loss_good", 0.0)), float(loss.get("loss_bad", 0.0))
        if g2b + b2g == 0:
            return good  # the chain starts good and stays there
        share_bad = g2b / (g2b + b2g)
        return share_bad * bad + (1 - share_bad) * good
    return 0.0


def _loss_text(loss: Mapping[str, Any]) -> str:
    model = loss.get("model", "none")
    if model == "bernoulli":
        return f"bernoulli {number_text(loss['probability'])}"
    if model == "gilbert_elliott":
        values = (loss[key] for key in ("good_to_bad", "bad_to_good", "loss_good", "loss_bad"))
        return "gilbert_elliott " + "/".join(number_text(v) for v in values)
    return "none"


@dataclass(frozen=True)
class LinkSetting:
    """One link setting of the grid: a rate and a loss model, or an outage at the
    mission's rate (``loss`` None: the mission's own), or a reference's lossless link."""

    kind: str  # "grid", "outage" or "reference"
    rate_bps: float
    loss: LossSpec | None = None
    outage: Outage | None = None

    @property
    def token(self) -> str:
        """Its part of a cell's folder name (unique within a sweep)."""
        if self.kind == "reference":
            return "ref"
        rate = f"r{number_text(self.rate_bps)}"
        if self.outage is not None:
            o = self.outage
            return f"{rate}-out{number_text(o.duration_s)}s-at{number_text(o.start_s)}s"
        return f"{rate}-{self.loss.token}" if self.loss is not None else rate

    def loss_section(self, facts: MissionFacts) -> dict[str, Any]:
        """The ``[link.loss]`` its cells run with."""
        if self.kind == "reference":
            return LossSpec("none").applied_to(facts.loss)
        return self.loss.applied_to(facts.loss) if self.loss is not None else dict(facts.loss)

    def describe(self, facts: MissionFacts) -> dict[str, Any]:
        """For sweep.json and the plots: what the link of its cells is."""
        loss = self.loss_section(facts)
        return {
            "setting": self.token,
            "kind": self.kind,
            "rate_bps": self.rate_bps,
            "loss": self.loss.text if self.loss is not None else "mission",
            "loss_section": loss,
            "loss_text": _loss_text(loss),
            "loss_probability": mean_loss_probability(loss),
            "outage": self.outage.as_dict() if self.outage is not None else None,
            "outage_text": self.outage.text if self.outage is not None else None,
        }


@dataclass(frozen=True)
class Cell:
    """One run of the sweep: a link setting, a strategy and a seed."""

    setting: LinkSetting
    strategy: str
    seed: int

    @property
    def reference(self) -> bool:
        return self.setting.kind == "reference"

    @property
    def name(self) -> str:
        """Its folder's name, e.g. ``r2400-bern0.1_multi_s1`` or ``ref_full_s0``."""
        return f"{self.setting.token}_{self.strategy}_s{self.seed}"

    @property
    def group(self) -> tuple[str, str]:
        """What its figures are aggregated over seeds by."""
        return (self.setting.token, self.strategy)


def link_settings(
    facts: MissionFacts,
    rates: Sequence[float],
    losses: Sequence[LossSpec],
    outages: Sequence[OutageSpec],
) -> list[LinkSetting]:
    """The rates crossed with the loss models, then one setting per outage at the mission's
    own rate and loss."""
    settings = [LinkSetting("grid", float(rate), loss) for rate in rates for loss in losses]
    settings += [
        LinkSetting("outage", facts.rate_bps, None, resolve_outage(spec, facts)) for spec in outages
    ]
    tokens = [setting.token for setting in settings]
    duplicates = sorted({token for token in tokens if tokens.count(token) > 1})
    if duplicates:
        raise UsageError(f"the grid has the same link setting twice: {', '.join(duplicates)}")
    return settings


def reference_setting(facts: MissionFacts) -> LinkSetting:
    """The references' link: the mission's rate, lossless, no outage (``full`` runs it
    unlimited)."""
    return LinkSetting("reference", facts.rate_bps, LossSpec("none"))


def expand_grid(
    facts: MissionFacts,
    settings: Sequence[LinkSetting],
    strategies: Sequence[str],
    seeds: Sequence[int],
) -> list[Cell]:
    """Every cell, in the order they run: the references of every seed first (every gain
    needs them), then seed by seed, setting by setting, strategy by strategy."""
    reference = reference_setting(facts)
    cells = [Cell(reference, strategy, seed) for seed in seeds for strategy in REFERENCES]
    cells += [
        Cell(setting, strategy, seed)
        for seed in seeds
        for setting in settings
        for strategy in strategies
    ]
    return cells


def _toml_outage(outage: Mapping[str, Any]) -> str:
    parts = []
    if outage.get("robots") is not None:
        robots = ", ".join(str(int(robot)) for robot in outage["robots"])
        parts.append(f"robots = [{robots}]")
    parts.append(f"start_s = {float(outage['start_s'])!r}")
    parts.append(f"end_s = {float(outage['end_s'])!r}")
    return "{" + ", ".join(parts) + "}"


def cell_overrides(cell: Cell, facts: MissionFacts) -> list[str]:
    """The ``--set`` items that make the mission this cell (after the user's own)."""
    setting = cell.setting
    sets = [f'strategy.name="{cell.strategy}"']
    if cell.reference:
        unlimited = "true" if cell.strategy == "full" else "false"
        sets += [f"link.unlimited={unlimited}", *LossSpec("none").overrides(), "link.outages=[]"]
    else:
        sets += ["link.unlimited=false", f"link.rate_bps={float(setting.rate_bps)!r}"]
        if setting.loss is not None:
            sets += setting.loss.overrides()
        if setting.outage is not None:
            outages = [*facts.outages, setting.outage.as_dict()]
            sets.append("link.outages=[" + ", ".join(_toml_outage(o) for o in outages) + "]")
    return sets + seed_overrides(cell.seed)


def seed_overrides(seed: int) -> list[str]:
    """The mission overrides of one seed: the link's loss and the camera's noise."""
    return [f"link.seed={int(seed)}", f"camera.seed={int(seed)}"]


# --- the figures -----------------------------------------------------------------------


def _at(data: Any, *path: str) -> Any:
    for key in path:
        if not isinstance(data, Mapping):
            return None
        data = data.get(key)
    return data


def _finite(value: Any) -> float | None:
    """A number that is finite, else None (booleans are not numbers here)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def cell_figures(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """What the sweep keeps of a cell's metrics.json; a missing key is None."""
    return {
        "position_error_mean_px": _at(metrics, "position_error_px", "mean"),
        "position_error_std_px": _at(metrics, "position_error_px", "std"),
        "heading_error_mean_rad": _at(metrics, "heading_error_rad", "mean"),
        "inter_robot_edges": _at(metrics, "inter_robot_edges"),
        "false_inter_robot_edges": _at(metrics, "false_inter_robot_edges", "count"),
        "bytes_sent": _at(metrics, "bytes_sent"),
        "inter_robot_edges_per_kb": _at(metrics, "inter_robot_edges_per_kb"),
        "link_airtime_bytes": _at(metrics, "link_airtime_bytes"),
        "error_over_time": _at(metrics, "error_over_time"),
        "images_sent": _at(metrics, "images_sent"),
        "images_useful": _at(metrics, "images_useful"),
        "link": _at(metrics, "link"),
        "realtime_factor": _at(metrics, "realtime_factor"),
        "graph_completeness": _at(metrics, "graph_completeness"),
        "recovery_bytes": _at(metrics, "recovery_bytes"),
        "resent_msgs": _at(metrics, "resent_msgs"),
    }


def cooperation_gain(error: Any, error_none: Any, error_full: Any) -> float | None:
    """g = (E_none - E) / (E_none - E_full); None when a figure is missing or not finite,
    or when E_none and E_full are (within GAIN_EPSILON_PX) the same."""
    e, e_none, e_full = _finite(error), _finite(error_none), _finite(error_full)
    if e is None or e_none is None or e_full is None:
        return None
    denominator = e_none - e_full
    if abs(denominator) <= GAIN_EPSILON_PX:
        return None
    return (e_none - e) / denominator


def reference_errors(records: Iterable[Mapping[str, Any]]) -> dict[int, dict[str, float | None]]:
    """Seed -> {"none": E_none, "full": E_full} from the reference cells' records."""
    found: dict[int, dict[str, float | None]] = {}
    for record in records:
        if record.get("kind") != "reference":
            continue
        errors = found.setdefault(int(record["seed"]), dict.fromkeys(REFERENCES))
        errors[record["strategy"]] = _finite(_at(record, "figures", "position_error_mean_px"))
    return found


def reference_means(records: Iterable[Mapping[str, Any]]) -> dict[str, float | None]:
    """E_none and E_full, each the mean over the seeds that have it (for the plots)."""
    by_seed = reference_errors(records)
    return {name: _mean(errors.get(name) for errors in by_seed.values()) for name in REFERENCES}


def with_gains(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The records, each with its ``gain`` against its own seed's references."""
    refs = reference_errors(records)
    out = []
    for record in records:
        ref = refs.get(int(record["seed"]), {})
        error = _at(record, "figures", "position_error_mean_px")
        gain = cooperation_gain(error, ref.get("none"), ref.get("full"))
        out.append({**record, "gain": gain})
    return out


def _completeness(value: Any) -> float | None:
    """A completeness figure: a number, or the smallest number of a dict of them."""
    number = _finite(value)
    if number is not None:
        return number
    if isinstance(value, Mapping):
        numbers = [n for n in (_completeness(v) for v in value.values()) if n is not None]
        return min(numbers) if numbers else None
    return None


def _mean(values: Iterable[Any]) -> float | None:
    numbers = [n for n in (_finite(v) for v in values) if n is not None]
    return statistics.fmean(numbers) if numbers else None


def _minimum(values: Iterable[Any]) -> float | None:
    numbers = [n for n in values if n is not None]
    return min(numbers) if numbers else None


def aggregate(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per (setting, strategy), in the order the records come: the figures over seeds.

    ``error_mean_px`` is the mean over seeds of each run's mean position error and
    ``error_std_px`` their sample standard deviation (None with fewer than two seeds);
    ``gain_mean`` the mean of the per-seed gains that could be computed (``gain_by_seed``);
    ``completeness_min`` the smallest per-seed completeness at the last frame and after
    the drain (None where no run reported it)."""
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for record in records:
        groups.setdefault((record["setting"], record["strategy"]), []).append(record)
    out = []
    for (setting, strategy), members in groups.items():
        members = sorted(members, key=lambda r: r["seed"])
        done = [r for r in members if r.get("status") in FINISHED and r.get("figures")]
        figures = [r["figures"] for r in done]
        errors = [
            e for e in (_finite(f.get("position_error_mean_px")) for f in figures) if e is not None
        ]
        gains = {str(r["seed"]): r.get("gain") for r in done}
        completeness = [f.get("graph_completeness") for f in figures]
        out.append(
            {
                "setting": setting,
                "strategy": strategy,
                "kind": members[0].get("kind"),
                "seeds": [r["seed"] for r in members],
                "seeds_done": [r["seed"] for r in done],
                "failed_seeds": [r["seed"] for r in members if r.get("status") == FAILED],
                "not_run_seeds": [
                    r["seed"] for r in members if r.get("status") in (PENDING, INTERRUPTED)
                ],
                "error_mean_px": statistics.fmean(errors) if errors else None,
                "error_std_px": statistics.stdev(errors) if len(errors) >= 2 else None,
                "vertex_std_mean_px": _mean(f.get("position_error_std_px") for f in figures),
                "heading_error_mean_rad": _mean(f.get("heading_error_mean_rad") for f in figures),
                "gain_mean": _mean(gains.values()),
                "gain_by_seed": gains,
                "completeness_min": {
                    key: _minimum(_completeness(_at(c, key)) for c in completeness)
                    for key in ("at_last_frame", "after_drain")
                },
                "inter_robot_edges_mean": _mean(f.get("inter_robot_edges") for f in figures),
                "false_edges_mean": _mean(f.get("false_inter_robot_edges") for f in figures),
                "bytes_sent_mean": _mean(f.get("bytes_sent") for f in figures),
                "edges_per_kb_mean": _mean(f.get("inter_robot_edges_per_kb") for f in figures),
                "images_sent_mean": _mean(f.get("images_sent") for f in figures),
                "images_useful_mean": _mean(f.get("images_useful") for f in figures),
                "times_capacity_mean": _mean(
                    _at(f, "link", "times_capacity_mean") for f in figures
                ),
                "over_capacity_steps_mean": _mean(
                    _at(f, "link", "over_capacity_steps") for f in figures
                ),
                "recovery_bytes_mean": _mean(f.get("recovery_bytes") for f in figures),
                "resent_msgs_mean": _mean(f.get("resent_msgs") for f in figures),
                "realtime_factor_mean": _mean(f.get("realtime_factor") for f in figures),
            }
        )
    return out


def counts(records: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    statuses = [r.get("status") for r in records]
    return {
        "cells": len(records),
        **{status: statuses.count(status) for status in (DONE, SKIPPED, FAILED)},
        "not_run": statuses.count(PENDING) + statuses.count(INTERRUPTED),
    }


# --- the table -------------------------------------------------------------------------


def _fmt(value: Any, digits: int = 2) -> str:
    number = _finite(value)
    return "n/a" if number is None else f"{number:.{digits}f}"


def _count(value: Any) -> str:
    number = _finite(value)
    if number is None:
        return "n/a"
    return str(int(number)) if number.is_integer() else f"{number:.1f}"


def _error_cell(row: Mapping[str, Any]) -> str:
    if row["error_mean_px"] is None:
        return "failed" if row["failed_seeds"] else "not run"
    text = _fmt(row["error_mean_px"])
    if row["error_std_px"] is not None:
        text += f" ± {_fmt(row['error_std_px'])}"
    return text


def _gain_cell(row: Mapping[str, Any]) -> str:
    text = _fmt(row["gain_mean"])
    per_seed = list(row["gain_by_seed"].values())
    if len(per_seed) > 1:
        text += " (" + ", ".join(_fmt(g) for g in per_seed) + ")"
    return text


def _kilobytes(value: Any) -> str:
    number = _finite(value)
    return "n/a" if number is None else f"{number / 1000:.1f}"


def _link_cell(row: Mapping[str, Any]) -> str:
    use = _finite(row["times_capacity_mean"])
    if use is None:
        return "n/a"
    text = f"{100 * use:.0f}%"
    over = _finite(row["over_capacity_steps_mean"])
    if over:
        text += f" ({_count(over)} steps over)"
    return text


def _completeness_cell(row: Mapping[str, Any]) -> str:
    last, drained = (row["completeness_min"][key] for key in ("at_last_frame", "after_drain"))
    if last is None and drained is None:
        return "n/a"
    return f"{_fmt(last)} → {_fmt(drained)}"


def _seeds_cell(row: Mapping[str, Any]) -> str:
    parts = []
    if row["failed_seeds"]:
        parts.append(", ".join(str(s) for s in row["failed_seeds"]))
    if row["not_run_seeds"]:
        parts.append("not run: " + ", ".join(str(s) for s in row["not_run_seeds"]))
    return "; ".join(parts) or "-"


TABLE_HEADER = (
    "| rate (bit/s) | loss | outage | strategy | error (px), mean ± std over seeds "
    "| gain (per seed) | inter-robot edges | false edges | sent (kB) | edges per kB "
    "| images sent → useful | link use | completeness (last frame → drained) "
    "| failed seeds |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def table_row(row: Mapping[str, Any], setting: Mapping[str, Any]) -> str:
    """One row of sweep.md: an aggregate, ``setting`` its link as ``describe`` gives it."""
    strategy = row["strategy"]
    rate = number_text(setting["rate_bps"])
    if row["kind"] == "reference":
        strategy = f"{strategy} (reference)"
        rate = "unlimited" if row["strategy"] == "full" else rate
    images = f"{_count(row['images_sent_mean'])} → {_count(row['images_useful_mean'])}"
    cells = [
        rate,
        setting["loss_text"],
        setting["outage_text"] or "-",
        strategy,
        _error_cell(row),
        _gain_cell(row),
        _count(row["inter_robot_edges_mean"]),
        _count(row["false_edges_mean"]),
        _kilobytes(row["bytes_sent_mean"]),
        _fmt(row["edges_per_kb_mean"], 3),
        images,
        _link_cell(row),
        _completeness_cell(row),
        _seeds_cell(row),
    ]
    return "| " + " | ".join(cells) + " |"


def markdown_table(
    facts: MissionFacts,
    settings: Mapping[str, Mapping[str, Any]],
    aggregates: Sequence[Mapping[str, Any]],
    records: Sequence[Mapping[str, Any]],
    *,
    plots: Sequence[str] = (),
    interrupted: bool = False,
    sections: Sequence[str] = (),
) -> str:
    """sweep.md: what ran, the references per seed, one row per (setting, strategy), then
    the lines of ``sections`` (the paired comparison) and the plots."""
    tally = counts(records)
    seeds = sorted({int(r["seed"]) for r in records})
    refs = reference_errors(records)
    lines = [
        f"# Sweep of mission `{facts.name}`",
        "",
        f"{tally['cells']} cells over seeds {', '.join(map(str, seeds))}: "
        f"{tally[DONE]} ran, {tally[SKIPPED]} done earlier, {tally[FAILED]} failed, "
        f"{tally['not_run']} not run{' (interrupted)' if interrupted else ''}. "
        f"{facts.steps} steps with frames, of {number_text(facts.step_s)} s; the mission's link is "
        f"{number_text(facts.rate_bps)} bit/s.",
        "",
        "The gain is g = (E_none − E) / (E_none − E_full), paired by seed, E being the mean "
        "position error: E_none is strategy `none`, E_full is `full` on an unlimited lossless "
        "link, on the same mission and seed (0: no better than no communication, 1: as good "
        "as every image over a perfect link). Errors are the mean over seeds of each run's "
        "mean position error, ± their sample standard deviation; link use is the mean bytes "
        "per channel per step against capacity; sent is every byte the agents handed the "
        "link (envelopes with their headers, acknowledgements, segments sent again), edges "
        "per kB the inter-robot edges found per 1000 of those bytes, and false edges the "
        "inter-robot edges whose measurement is off the truth by more than the threshold "
        "each run's metrics.json states (means over seeds). Gilbert-Elliott loss reads "
        "good_to_bad/bad_to_good/loss_good/loss_bad. The plots show the rate x loss "
        "settings; the outage settings are in this table only.",
        "",
        "| seed | E_none (px) | E_full (px) |",
        "|---|---|---|",
        *(
            f"| {seed} | {_fmt(refs.get(seed, {}).get('none'))} "
            f"| {_fmt(refs.get(seed, {}).get('full'))} |"
            for seed in seeds
        ),
        "",
        TABLE_HEADER,
        *(table_row(row, settings[row["setting"]]) for row in aggregates),
    ]
    failed = [r for r in records if r.get("status") == FAILED]
    if failed:
        lines += ["", "Failed cells:", ""]
        lines += [
            f"- `{r['cell']}`: exit code {r.get('exit_code')}; see `{r['folder']}/run.log`"
            for r in failed
        ]
    lines += ["", *sections]
    for plot in plots:
        lines += [f"![{plot}]({plot})", ""]
    return "\n".join(lines)
