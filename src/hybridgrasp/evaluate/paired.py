"""``hybridgrasp evaluate paired``: two evaluated methods compared grasp by grasp on the scenes both saw.

Table 1's means over five seeds hide how much two methods differ on the same scenes. The evaluation logs
hold every grasp with its scene's seed, so the comparison can be paired: the grasps only one method won
decide it, and the exact McNemar test says how likely so lopsided a split is if the two were equal.

Clutter rounds are compared round by round instead (after the first grasp two methods no longer see the same
bin): the objects each cleared from the same starting scene, with the Wilcoxon signed-rank test on the
differences; per object, the rounds in which only one of the two cleared it (McNemar again).

Several pairs (``A1 B1 A2 B2 ...``: one per training seed, say a run against its own first phase) are compared
each as above and then pooled on the scenes all of them saw: each scene's difference averaged over the pairs, and
the Wilcoxon signed-rank test on those means. That asks whether these runs, taken together, beat their partners
on the same scenes; the training runs are held fixed. Whether another training seed would do the same is the
t-test across the pairs' own mean differences, with one degree of freedom fewer than pairs, printed beside it.

`evaluate` also writes each column's outcomes to ``outcomes/METHOD-nN.json`` (each grasp's scene, object,
success and pixel for single objects; each round's objects and what it cleared for clutter): a few tens of
kilobytes where the logs take tens of megabytes, so that a published evaluation can be kept, and compared
with, after its logs are gone. This reads the logs where they are and those files where they are not.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tyro.conf import Positional

from hybridgrasp.config import Validated, require_int
from hybridgrasp.errors import UserError
from hybridgrasp.evaluate.stats import mcnemar_exact
from hybridgrasp.sim.grasp import Grasp, wrap_angle


@dataclass(frozen=True)
class PairedConfig(Validated):
    """Compare two `evaluate` outputs on their common scenes: discordant grasps and the exact McNemar test."""

    methods: Positional[tuple[str, ...]]
    """A and B: each an `evaluate --out` directory, DIR:LABEL where it holds several methods. More pairs
    (A1 B1 A2 B2 ...: one per training seed) are compared each, then pooled scene by scene."""
    trials: int = 100
    """The table column (grasps per seed; for clutter, rounds per seed) to compare."""
    json: bool = False
    """Print the results as one JSON object on stdout."""

    def validate(self) -> None:
        require_int("trials", self.trials, 1, 999)
        if len(self.methods) < 2 or len(self.methods) % 2:
            raise ValueError(f"give A and B, or pairs A1 B1 A2 B2 ...: {len(self.methods)} evaluations given")


@dataclass(frozen=True)
class Round:
    """One clutter round's outcome."""

    objects: tuple[str, ...]
    placed: int
    cleared: tuple[str, ...]
    attempts: int
    successes: int


@dataclass(frozen=True)
class Outcomes:
    label: str
    directory: Path
    grasps: dict[tuple[int, int], tuple[str, bool, Grasp]]
    """(scene seed, step) -> (object, success, grasp)."""
    rounds: dict[int, Round]
    """Scene seed -> the round (clutter logs only; empty for single-object episodes)."""


def one_method(spec: str, n: int, methods: set[str], what: str) -> str:
    """The one method that DIR[:LABEL] names among those an `evaluate --out` directory holds at n trials."""
    directory, _, label = spec.partition(":")
    if not methods:
        raise UserError(f"{directory} has no n={n} {what}{f' for {label!r}' if label else ''}")
    if len(methods) > 1:
        raise UserError(f"{directory} holds {', '.join(sorted(methods))}: name one as {directory}:LABEL")
    return next(iter(methods))


def method_logs(spec: str, n: int) -> tuple[str, list[Path]]:
    """The one method DIR[:LABEL] names in an `evaluate --out` directory, and its n-trial column's logs."""
    directory, _, label = spec.partition(":")
    logs = Path(directory) / "logs"
    if not logs.is_dir():
        raise UserError(f"{directory} is not an `evaluate --out` directory (no logs/ inside)")
    files = sorted(logs.glob(f"{label or '*'}-n{n}-seed*.mcap"))
    method = one_method(spec, n, {f.name.rsplit(f"-n{n}-seed", 1)[0] for f in files}, "logs")
    return method, files


def read_outcomes(spec: str, n: int) -> Outcomes:
    """Every grasp of one method's n-trial column, keyed by the scene it was made in: from the evaluation's logs,
    or from its ``outcomes/`` file where the logs are gone."""
    from hybridgrasp.logs.reader import read_episodes

    directory, _, label = spec.partition(":")
    logs, kept = Path(directory) / "logs", Path(directory) / "outcomes"
    if not logs.is_dir() and not kept.is_dir():
        raise UserError(f"{directory} is not an `evaluate --out` directory (no logs/ or outcomes/ inside)")
    if not logs.is_dir() or not any(logs.glob("*.mcap")):  # the logs are gone (the configs beside them may stay)
        files = sorted(kept.glob(f"{label or '*'}-n{n}.json"))
        method = one_method(spec, n, {f.name.rsplit(f"-n{n}.json", 1)[0] for f in files}, "outcomes")
        return load_outcomes(kept / f"{method}-n{n}.json", Path(directory))
    method, files = method_logs(spec, n)
    return episode_outcomes(method, Path(directory), (e for f in files for e in read_episodes(f, images=False)))


def episode_outcomes(method: str, directory: Path, episodes) -> Outcomes:
    grasps, rounds = {}, {}
    for episode in episodes:
        for s in episode.steps:
            grasps[(episode.seed, s.step)] = (s.object_name or episode.objects[0], s.success, s.grasp)
        if episode.layout != "single":
            rounds[episode.seed] = Round(episode.objects, episode.placed, episode.cleared, len(episode.steps),
                                         episode.successes)
    return Outcomes(method, directory, grasps, rounds)


OUTCOMES_FORMAT = "hybridgrasp-outcomes/1"


def write_outcomes(path: Path, outcomes: Outcomes) -> None:
    """One column's outcomes as JSON: its rounds for clutter, its grasps for single objects (what `paired` reads)."""
    body = ({"rounds": [[seed, list(r.objects), r.placed, list(r.cleared), r.attempts, r.successes]
                        for seed, r in sorted(outcomes.rounds.items())]} if outcomes.rounds else
            {"grasps": [[seed, step, name, ok, g.u, g.v, g.angle]
                        for (seed, step), (name, ok, g) in sorted(outcomes.grasps.items())]})
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"format": OUTCOMES_FORMAT, "method": outcomes.label, **body}) + "\n")


def load_outcomes(path: Path, directory: Path) -> Outcomes:
    try:
        data = json.loads(path.read_text())
        if data.get("format") != OUTCOMES_FORMAT:
            raise ValueError(f"format {data.get('format')!r}, not {OUTCOMES_FORMAT!r}")
        grasps = {(int(seed), int(step)): (str(name), bool(ok), Grasp(int(u), int(v), float(angle)))
                  for seed, step, name, ok, u, v, angle in data.get("grasps", [])}
        rounds = {int(seed): Round(tuple(objects), int(placed), tuple(cleared), int(attempts), int(successes))
                  for seed, objects, placed, cleared, attempts, successes in data.get("rounds", [])}
        return Outcomes(str(data["method"]), directory, grasps, rounds)
    except (OSError, ValueError, TypeError, AttributeError, KeyError) as e:  # JSONDecodeError is a ValueError
        raise UserError(f"{path} is not a readable outcomes file ({type(e).__name__}: {e})") from None


def signed_rank_p(d: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p of paired differences (zeros dropped); 1 where all are zero."""
    from scipy.stats import wilcoxon

    return float(wilcoxon(d, zero_method="wilcox").pvalue) if np.any(d != 0) else 1.0


def compare_rounds(a: Outcomes, b: Outcomes) -> dict:
    """Round by round on the starting scenes both saw: objects cleared, the Wilcoxon signed-rank test on the
    per-round differences, bins emptied (McNemar), and per object the rounds only one of the two cleared it in."""
    common = sorted(set(a.rounds) & set(b.rounds))
    if not common:
        raise UserError(f"{a.directory} and {b.directory} share no round: evaluate both on the same seeds")
    diffs, emptied = [], [0, 0]
    per_object = defaultdict(lambda: [0, 0, 0, 0])  # both, only a, only b, neither (rounds it was placed in)
    for seed in common:
        ra, rb = a.rounds[seed], b.rounds[seed]
        if ra.objects != rb.objects:
            raise UserError(f"round {seed} starts with {', '.join(ra.objects)} for {a.label} but "
                            f"{', '.join(rb.objects)} for {b.label}: not the same object set or simulator settings")
        diffs.append(len(ra.cleared) - len(rb.cleared))
        full_a, full_b = len(ra.cleared) == ra.placed, len(rb.cleared) == rb.placed
        if full_a != full_b:
            emptied[0 if full_a else 1] += 1
        left_a, left_b = list(ra.cleared), list(rb.cleared)
        for name in ra.objects:  # an object can be placed twice: match each copy once
            ok_a, ok_b = name in left_a, name in left_b
            if ok_a:
                left_a.remove(name)
            if ok_b:
                left_b.remove(name)
            per_object[name][0 if ok_a and ok_b else 1 if ok_a else 2 if ok_b else 3] += 1
    d = np.asarray(diffs)
    p = signed_rank_p(d)

    def totals(o: Outcomes) -> dict:
        rs = [o.rounds[s] for s in common]
        attempts, placed = sum(r.attempts for r in rs), sum(r.placed for r in rs)
        return {"label": o.label, "directory": str(o.directory), "rounds": len(o.rounds),
                "dr": sum(len(r.cleared) for r in rs) / placed, "gsr": sum(r.successes for r in rs) / attempts,
                "emptied": sum(len(r.cleared) == r.placed for r in rs)}

    objects = {name: {"rounds": sum(c), "only_a": c[1], "only_b": c[2], "a": (c[0] + c[1]) / sum(c),
                      "b": (c[0] + c[2]) / sum(c), "p": mcnemar_exact(c[1], c[2])}
               for name, c in sorted(per_object.items())}
    return {"a": totals(a), "b": totals(b), "rounds": len(common), "a_more": int((d > 0).sum()),
            "b_more": int((d < 0).sum()), "ties": int((d == 0).sum()), "mean_difference": float(d.mean()),
            "p": p, "only_a_emptied": emptied[0], "only_b_emptied": emptied[1],
            "emptied_p": mcnemar_exact(*emptied), "objects": objects}


def _rounds_text(result: dict) -> str:
    a, b = result["a"], result["b"]
    lines = [f"paired on {result['rounds']} common rounds: A = {a['label']} ({a['directory']}), "
             f"B = {b['label']} ({b['directory']})",
             f"  DR  A {100 * a['dr']:.1f} %  B {100 * b['dr']:.1f} %   GSR  A {100 * a['gsr']:.1f} %  "
             f"B {100 * b['gsr']:.1f} %",
             f"  objects cleared: A more in {result['a_more']} rounds, B more in {result['b_more']}, "
             f"equal in {result['ties']}; mean A - B {result['mean_difference']:+.2f} per round; "
             f"Wilcoxon signed-rank p = {result['p']:.2g}",
             f"  bin emptied: A {a['emptied']}, B {b['emptied']}; only A {result['only_a_emptied']}, "
             f"only B {result['only_b_emptied']}, McNemar p = {result['emptied_p']:.2g}",
             f"  {'object':<14} {'rounds':>6} {'A %':>6} {'B %':>6} {'only A':>7} {'only B':>7} {'p':>9}"]
    for name, r in result["objects"].items():
        lines.append(f"  {name:<14} {r['rounds']:6d} {100 * r['a']:6.1f} {100 * r['b']:6.1f} {r['only_a']:7d} "
                     f"{r['only_b']:7d} {r['p']:9.2g}")
    lines.append("  per object: the rounds it was placed in, cleared by A / B, and those only one of them cleared "
                 "it in")
    return "\n".join(lines)


def _apart(x: Grasp, y: Grasp) -> tuple[float, float]:
    """Pixel distance and jaw-line angle difference (degrees, 0-90) between two grasps."""
    return math.hypot(x.u - y.u, x.v - y.v), math.degrees(abs(wrap_angle(x.angle - y.angle)))


def compare(a: Outcomes, b: Outcomes) -> dict:
    common = sorted(set(a.grasps) & set(b.grasps))
    if not common:
        raise UserError(f"{a.directory} and {b.directory} share no scene: evaluate both on the same seeds")
    counts = defaultdict(lambda: [0, 0, 0, 0])  # both, only a, only b, neither
    lost = defaultdict(list)  # (pixels, degrees) between the two grasps where only B succeeded
    for key in common:
        (obj_a, ok_a, g_a), (obj_b, ok_b, g_b) = a.grasps[key], b.grasps[key]
        if obj_a != obj_b:
            raise UserError(f"scene {key[0]} holds {obj_a} for {a.label} but {obj_b} for {b.label}: "
                            "not the same object set or simulator settings")
        for name in (obj_a, "all"):
            counts[name][(0 if ok_a and ok_b else 1 if ok_a else 2 if ok_b else 3)] += 1
            if ok_b and not ok_a:
                lost[name].append(_apart(g_a, g_b))
    rows = {}
    for name, (both, only_a, only_b, neither) in sorted(counts.items()):
        total = both + only_a + only_b + neither
        apart = np.median(lost[name], axis=0).tolist() if lost[name] else [None, None]
        rows[name] = {"grasps": total, "a": (both + only_a) / total, "b": (both + only_b) / total, "both": both,
                      "only_a": only_a, "only_b": only_b, "neither": neither, "p": mcnemar_exact(only_a, only_b),
                      "only_b_pixels": apart[0], "only_b_degrees": apart[1]}
    return {"a": {"label": a.label, "directory": str(a.directory), "grasps": len(a.grasps)},
            "b": {"label": b.label, "directory": str(b.directory), "grasps": len(b.grasps)}, "objects": rows}


def _text(result: dict) -> str:
    a, b, rows = result["a"], result["b"], result["objects"]
    lines = [f"paired on {rows['all']['grasps']} common scenes: A = {a['label']} ({a['directory']}), "
             f"B = {b['label']} ({b['directory']})",
             f"  {'object':<14} {'A %':>6} {'B %':>6} {'only A':>7} {'only B':>7} {'p':>9}   only B: A apart by"]
    for name, r in sorted(rows.items(), key=lambda kv: kv[0] == "all"):
        apart = (f"{r['only_b_pixels']:5.1f} px {r['only_b_degrees']:4.0f} deg" if r["only_b"] else "")
        lines.append(f"  {name:<14} {100 * r['a']:6.1f} {100 * r['b']:6.1f} {r['only_a']:7d} {r['only_b']:7d} "
                     f"{r['p']:9.2g}   {apart}")
    lines += ["  p: two-sided exact McNemar test on the grasps only one of the two won",
              "  only B: A apart by: median pixel distance and jaw-angle difference of A's grasp from B's, "
              "on the scenes only B won"]
    return "\n".join(lines)


def scene_differences(a: Outcomes, b: Outcomes) -> dict[tuple[int, ...], tuple[float, ...]]:
    """Each common scene's A - B: for clutter a round's (objects cleared, bin emptied), keyed by its seed; for
    single objects a grasp's success, keyed by (seed, step)."""
    if a.rounds:
        return {(seed,): (len(a.rounds[seed].cleared) - len(b.rounds[seed].cleared),
                          int(len(a.rounds[seed].cleared) == a.rounds[seed].placed)
                          - int(len(b.rounds[seed].cleared) == b.rounds[seed].placed))
                for seed in set(a.rounds) & set(b.rounds)}
    return {key: (int(a.grasps[key][1]) - int(b.grasps[key][1]),) for key in set(a.grasps) & set(b.grasps)}


def pool(pairs: list[tuple[Outcomes, Outcomes]]) -> dict:
    """Several pairs on the scenes all of them saw: per scene the A - B differences averaged over the pairs, the
    Wilcoxon signed-rank test on those means (the runs held fixed), and the one-sample t-test across the pairs'
    mean differences (the runs as a sample of training seeds)."""
    from scipy.stats import ttest_1samp

    per_pair = [scene_differences(a, b) for a, b in pairs]
    common = sorted(set.intersection(*(set(d) for d in per_pair)))
    if not common:
        raise UserError("the pairs share no scene: evaluate every run on the same seeds")

    def placed(o: Outcomes, key: tuple[int, ...]):
        return o.rounds[key[0]].objects if o.rounds else o.grasps[key][0]

    first = pairs[0][0]
    for a, _ in pairs[1:]:  # each pair's own A and B were matched by compare; here the pairs with each other
        for key in common:
            if placed(a, key) != placed(first, key):
                raise UserError(f"scene {key[0]} holds other objects for {a.label} than for {first.label}: the pairs "
                                "were not evaluated on the same object set or simulator settings")
    d = np.array([[pair[key] for key in common] for pair in per_pair], dtype=np.float64)  # pairs x scenes x kinds
    names = ("cleared", "emptied") if first.rounds else ("success",)
    result = {"pairs": len(pairs), "scenes": len(common)}
    for k, name in enumerate(names):
        mean = d[:, :, k].mean(axis=0)
        runs = d[:, :, k].mean(axis=1)
        result[name] = {
            "mean_difference": float(mean.mean()), "a_more": int((mean > 0).sum()), "b_more": int((mean < 0).sum()),
            "ties": int((mean == 0).sum()),
            "p": signed_rank_p(mean),
            "per_pair": runs.tolist(),
            "t_p": float(ttest_1samp(runs, 0.0).pvalue) if len(runs) > 1 and np.ptp(runs) > 0 else None}
    return result


def _pooled_text(result: dict, unit: str) -> str:
    lines = [f"pooled over {result['pairs']} pairs on the {result['scenes']} {unit}s all of them saw "
             f"(each {unit}'s A - B averaged over the pairs):"]
    for name, r in result.items():
        if not isinstance(r, dict):
            continue
        t = "" if r["t_p"] is None else f"; t-test across the pairs p = {r['t_p']:.2g} (df {result['pairs'] - 1})"
        lines.append(f"  {name}: mean A - B {r['mean_difference']:+.3f} per {unit} (per pair "
                     f"{', '.join(f'{x:+.3f}' for x in r['per_pair'])}); A ahead in {r['a_more']} {unit}s, "
                     f"B in {r['b_more']}, equal in {r['ties']}; Wilcoxon signed-rank p = {r['p']:.2g}{t}")
    return "\n".join(lines)


def run(cfg: PairedConfig) -> tuple[dict, str]:
    outcomes = [read_outcomes(spec, cfg.trials) for spec in cfg.methods]
    if len({bool(o.rounds) for o in outcomes}) > 1:
        raise UserError("some of the evaluations are of clutter rounds and others of single-object grasps")
    pairs = list(zip(outcomes[::2], outcomes[1::2], strict=True))
    results = []
    for a, b in pairs:
        result = compare_rounds(a, b) if a.rounds else compare(a, b)
        result["trials"] = cfg.trials
        results.append(result)
    text = "\n".join((_rounds_text if outcomes[0].rounds else _text)(r) for r in results)
    if len(pairs) == 1:
        return results[0], text
    pooled = pool(pairs)
    return ({"pairs": results, "pooled": pooled, "trials": cfg.trials},
            text + "\n" + _pooled_text(pooled, "round" if outcomes[0].rounds else "grasp"))
