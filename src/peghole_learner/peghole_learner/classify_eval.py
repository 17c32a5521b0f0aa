"""``peghole classify eval``: the skill library's HMMs and threshold model on held-out reactions.

Each demonstration's reaction is streamed sample by sample (50 Hz) through the online scorer
exactly as the classifier node does (sliding window W, the same ScorerConfig as
config/classifier.yaml), from W samples before the first contact to the end of the hole
search, against the library's hole-search HMMs and their threshold model.

Definitions (stated in the output):

* first contact: the first sample of the demonstration's hole-search segment (the plate
  pushes back with 3 N);
* decision: the first sample at least ``min_contact_samples`` after first contact (default 90:
  1.8 s, the skill executor's ``dwell_s``, the press and the probe's wobble: ``--dwell-s``) at
  which the best skill has stayed the same for ``stable_samples`` consecutive samples
  (default 1: the node's "auto" takes the newest classification after the dwell); the skill and the
  familiar / unfamiliar flag (margin over the TM with hysteresis) at that sample are the
  decision, its distance from first contact is the latency. A demonstration whose best skill
  never settles is decided at the end of its hole search.
* direction_accuracy: decisions on rectangle data naming the skill of the demonstration's
  staged direction; familiar_rate: rectangle decisions that are familiar; unfamiliar_rate:
  decisions on the other pegs' data that are unfamiliar.
* familiar also needs the best skill's log-likelihood per sample above a floor calibrated on the
  library's own training reactions only (``calibrate_loglik_floor``: their 0.1 % quantile minus
  2 nats), unless ``--no-loglik-gate``: the TM compares patterns, and a reaction unlike any
  state (another peg's) can still be explained best by one tolerant state of one skill.
* ``at_search_end``: the same figures for the window that ends with the hole search (the peg
  tilted, its corner in the hole), the latency then being the search's length. The first contact
  carries the direction only while the peg is pressed flat (the skills' ``contact_settle``: the
  plate then pushes back beside the hole); a peg landing on one corner, as the servo's deflection
  tilts it, reacts alike from all four directions. The tilted contact tells them apart more
  surely; both are reported.
* ``robot_first_contact`` (``--robot N``): the robot's own approaches (in process, the skills'
  execution settings: the peg pressed flat for ``contact_settle`` after contact, then wobbled
  once, ``contact_probe_deg``, as the "auto" goal does before it asks the classifier), decided
  ``--dwell-s`` after the first contact, on
  rectangle starts (direction, familiar) and on the ``--unfamiliar-shapes`` (unfamiliar). The
  demonstrations' hand re-aims the peg so that only a corner overhangs the hole and presses
  while ramping its force, so its first contact carries less of the direction than the robot's.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EvalConfig:
    window: int = 50
    min_contact_samples: int = 90
    stable_samples: int = 1
    delta: float = 0.0
    hysteresis: float = 2.0
    tm_variant: str = "uniform"
    loglik_gate: bool = True


def training_sequences(library, skill_type: str = "hole_search") -> list[np.ndarray]:
    """The reactions the library's HMMs were trained on (LIB/training/<skill>/reactions.npz)."""
    out = []
    for skill in sorted(library.of_type(skill_type), key=lambda s: s.skill_id):
        path = library.root / "training" / skill.skill_id / "reactions.npz"
        if path.exists():
            with np.load(path, allow_pickle=False) as z:
                out += [np.asarray(z[k], dtype=float) for k in z.files]
    return out


def _scorer(library, config: EvalConfig):
    from dataclasses import replace

    from peghole_classifier.online_scorer import OnlineScorer, ScorerConfig, calibrate_loglik_floor

    skills = sorted(library.of_type("hole_search"), key=lambda s: s.skill_id)
    hmms = [s.hmm for s in skills if s.hmm is not None]
    if len(hmms) < 2:
        raise ValueError(f"the library has {len(hmms)} hole-search HMMs; classification needs at least 2")
    directions = {s.hmm.skill_id: s.direction_deg for s in skills if s.hmm is not None}
    cfg = ScorerConfig(window=config.window, delta=config.delta, hysteresis=config.hysteresis,
                       tm_variant=config.tm_variant, min_decision_samples=min(config.window, config.min_contact_samples))
    scorer = OnlineScorer(hmms, config=cfg)
    floor = None
    if config.loglik_gate:
        train = [seq for seq in training_sequences(library) if len(seq) >= config.window]
        if train:
            floor = calibrate_loglik_floor(scorer, train)
            scorer = OnlineScorer(hmms, config=replace(cfg, min_loglik_per_sample=floor))
    return scorer, directions, floor


def nearest_skill(directions: dict, direction_deg: float) -> str:
    """The skill id (of ``{skill_id: direction_deg}``) whose direction is nearest on the circle."""
    return min(directions, key=lambda sid: abs((directions[sid] - direction_deg + 180.0) % 360.0 - 180.0))


def decide(scorer, demo, config: EvalConfig) -> dict:
    """Stream one demonstration's reaction and return its decision (see the module docstring)."""
    seg = demo.segment("hole_search")
    first = max(0, seg.start - config.window)
    scorer.reset()
    best_run, last_best, decision = 0, None, None
    result = None
    for i in range(first, seg.stop):
        result = scorer.update(demo.wrench[i])
        if not result.accepted:
            continue
        since = i - seg.start
        best_run = best_run + 1 if result.best_skill == last_best else 1
        last_best = result.best_skill
        if decision is None and since >= config.min_contact_samples and best_run >= config.stable_samples:
            decision = (i, result.best_skill, result.decision, float(result.margin))
    end = (result.best_skill, result.decision == "familiar", float(result.margin))
    if decision is None:
        decision = (seg.stop - 1, result.best_skill, result.decision, float(result.margin))
    i, skill, familiar, margin = decision
    return {"skill": skill, "familiar": familiar == "familiar", "margin": margin,
            "latency_samples": int(i - seg.start), "settled": i < seg.stop - 1,
            "search_samples": int(seg.stop - seg.start), "skill_at_search_end": end[0], "familiar_at_search_end": end[1], "margin_at_search_end": end[2]}


def separability(familiar_margins, unfamiliar_margins) -> dict:
    """How far apart the familiar and unfamiliar margins (best skill - TM, nats) lie.

    A diagnostic, not a tuned figure: ``best_delta_in_hindsight`` is the threshold that, chosen
    on this very data, maximises familiar_rate + unfamiliar_rate of the margin alone (no
    likelihood gate, no hysteresis). If even it misses the goals, no setting of
    ``ScorerConfig.delta`` can meet them: the statistic itself does not separate the shapes.

    Parameters
    ----------
    familiar_margins, unfamiliar_margins : array_like, shape (n,) and (m,)

    Returns
    -------
    dict
        Quantiles (5, 50, 95 %) of both, and the hindsight threshold with its two rates (None
        when either side is empty).
    """
    fam = np.asarray(familiar_margins, dtype=float).ravel()
    unf = np.asarray(unfamiliar_margins, dtype=float).ravel()
    if np.isnan(fam).any() or np.isnan(unf).any():
        raise ValueError("margins must not be NaN (+-inf is allowed: a model that gives the window no density)")

    def quantiles(x):
        # Clipped so that the JSON stays valid when a model gave a window no density (-inf).
        return [round(float(q), 2) for q in np.quantile(np.clip(x, -1e12, 1e12), [0.05, 0.5, 0.95])] if x.size else None

    out = {"margin_familiar_q05_q50_q95": quantiles(fam), "margin_unfamiliar_q05_q50_q95": quantiles(unf),
           "best_delta_in_hindsight": None, "familiar_rate_in_hindsight": None, "unfamiliar_rate_in_hindsight": None}
    if fam.size and unf.size:
        finite = np.concatenate([fam, unf])
        finite = finite[np.isfinite(finite)]
        candidates = np.concatenate([finite, [finite.min() - 1.0 if finite.size else 0.0]])
        scores = [((fam > d).mean() + (unf <= d).mean(), -abs(d), d) for d in candidates]
        _score, _tie, best = max(scores)
        out.update(best_delta_in_hindsight=round(float(best), 2),
                   familiar_rate_in_hindsight=round(float((fam > best).mean()), 4),
                   unfamiliar_rate_in_hindsight=round(float((unf <= best).mean()), 4))
    return out


def evaluate(library, familiar_demos: list, unfamiliar_demos: list, config: EvalConfig | None = None) -> dict:
    """Figures of issue 4 on demonstrations (see the module docstring)."""
    config = config or EvalConfig()
    scorer, directions, floor = _scorer(library, config)

    def true_skill(demo):
        return nearest_skill(directions, demo.direction_deg)

    rows = []
    for demo in familiar_demos:
        d = decide(scorer, demo, config)
        rows.append({"shape": demo.shape, "seed": demo.seed, "direction_deg": demo.direction_deg,
                     "true_skill": true_skill(demo), **d, "correct": d["skill"] == true_skill(demo),
                     "correct_at_search_end": d["skill_at_search_end"] == true_skill(demo)})
    other = []
    for demo in unfamiliar_demos:
        d = decide(scorer, demo, config)
        other.append({"shape": demo.shape, "seed": demo.seed, "direction_deg": demo.direction_deg, **d})
    per_shape = {}
    for r in other:
        e = per_shape.setdefault(r["shape"], [0, 0])
        e[0] += not r["familiar"]
        e[1] += 1
    latencies = [r["latency_samples"] for r in rows + other]
    return {
        "familiar_demonstrations": len(rows), "unfamiliar_demonstrations": len(other),
        "direction_accuracy": round(sum(r["correct"] for r in rows) / len(rows), 4) if rows else None,
        "familiar_rate": round(sum(r["familiar"] for r in rows) / len(rows), 4) if rows else None,
        "unfamiliar_rate": round(sum(not r["familiar"] for r in other) / len(other), 4) if other else None,
        "unfamiliar_rate_per_shape": {k: round(v[0] / v[1], 4) for k, v in per_shape.items()},
        "at_search_end": {
            "direction_accuracy": round(sum(r["correct_at_search_end"] for r in rows) / len(rows), 4) if rows else None,
            "familiar_rate": round(sum(r["familiar_at_search_end"] for r in rows) / len(rows), 4) if rows else None,
            "unfamiliar_rate": round(sum(not r["familiar_at_search_end"] for r in other) / len(other), 4) if other else None,
            "latency_samples_median": float(np.median([r["search_samples"] for r in rows + other])) if latencies else None,
        },
        "decision_latency_samples_median": float(np.median(latencies)) if latencies else None,
        "decision_latency_samples_max": int(max(latencies)) if latencies else None,
        "settled_fraction": round(float(np.mean([r["settled"] for r in rows + other])), 4) if latencies else None,
        "separability": separability([r["margin"] for r in rows], [r["margin"] for r in other]),
        "config": config.__dict__, "min_loglik_per_sample": floor,
        "definitions": {k: v for k, v in (
            ("first_contact", "first sample of the hole-search segment (3 N push-back)"),
            ("decision", f"first sample >= {config.min_contact_samples} after first contact with the same best skill "
                         f"for {config.stable_samples} samples (else the end of the hole search)"),
            ("familiar", "best skill log-likelihood > TM + delta, with hysteresis"))},
        "rows": rows, "unfamiliar_rows": other,
    }


def robot_first_contacts(shape: str, trials: int, seed: int, progress=None) -> list[dict]:
    """The robot's own first contacts: ``trials`` approaches in process (direction i % 4, 5-10 mm
    from the hole with the vision error, as ``skills run``), each pressing the peg flat for the
    skills' ``contact_settle``, wobbling it (``contact_probe_deg``) and then holding it (the
    "auto" goal's approach and dwell).

    Returns a list of dicts: ``direction_deg``, ``wrench`` (n, 6) at 50 Hz from the start of
    the approach, ``contact`` (index of the first sample pressing with 3 N or more).
    """
    from peghole_dmp.execution import SkillExecutor, run_skill_in_process
    from peghole_dmp.skill_sequence import constant_dmp
    from peghole_learner.imitation import DIRECTIONS_DEG
    from peghole_learner.skills import execution_config, first_contact_index, random_start
    from peghole_sim_bridge.cell import Cell

    config = execution_config()
    cell = Cell()
    hold = int(round(config.contact_settle / 0.02)) + 5
    out = []
    for i in range(trials):
        direction = DIRECTIONS_DEG[i % 4]
        random_start(cell, shape, direction, np.random.default_rng([seed, i]), seed=seed * 1000 + i)
        executor = SkillExecutor("hole_search", constant_dmp(3, hold), cell.tcp_transform, n_steps=hold, config=config)
        log = run_skill_in_process(cell, executor, config.approach_timeout + 2.0).log
        wrench = np.vstack([log.approach_wrench, log.wrench])
        contact = first_contact_index(wrench, config.contact_force)
        if contact < len(wrench):
            out.append({"shape": shape, "direction_deg": float(direction), "wrench": wrench, "contact": contact})
        if progress is not None:
            progress()
    return out


def evaluate_robot(library, familiar: list[dict], unfamiliar: list[dict], dwell_samples: int,
                   config: EvalConfig | None = None) -> dict:
    """Classify the robot's first contacts as the "auto" goal does: the decision is the online
    scorer's output ``dwell_samples`` after the first contact (the node's ``dwell_s``)."""
    config = config or EvalConfig()
    scorer, directions, _floor = _scorer(library, config)

    def decide_contact(c):
        scorer.reset()
        result = None
        for w in c["wrench"][:c["contact"] + dwell_samples + 1]:
            result = scorer.update(w)
        return result

    rows = [(c, decide_contact(c)) for c in familiar]
    others = [decide_contact(c) for c in unfamiliar]
    n, m = len(rows), len(others)
    per_contact = [{"shape": c["shape"], "direction_deg": c["direction_deg"], "skill": r.best_skill,
                    "familiar": r.decision == "familiar", "margin": float(r.margin)}
                   for c, r in [*rows, *zip(unfamiliar, others)]]
    return {
        "contacts": n, "unfamiliar_contacts": m, "decision_latency_samples": dwell_samples,
        "direction_accuracy": round(sum(r.best_skill == nearest_skill(directions, c["direction_deg"]) for c, r in rows) / n, 4) if n else None,
        "familiar_rate": round(sum(r.decision == "familiar" for _c, r in rows) / n, 4) if n else None,
        "unfamiliar_rate": round(sum(r.decision != "familiar" for r in others) / m, 4) if m else None,
        "separability": separability([r.margin for _c, r in rows], [r.margin for r in others]),
        "definition": "the robot's own approach (executor, peg pressed flat for the skills' contact_settle, then "
                      "wobbled once: contact_probe_deg), "
                      f"decided {dwell_samples} samples after the first 3 N contact as the 'auto' goal does",
        "rows": per_contact,
    }


def _load(paths: list[str], teach: int | None, shapes: list[str], seed: int, quiet: bool) -> list:
    from peghole_learner.skills_cli import demonstrations_from_bags, teach_demonstrations

    demos = []
    for p in paths or []:
        demos += demonstrations_from_bags(p)
    if teach:
        for shape in shapes:
            demos += teach_demonstrations(shape, teach, seed, quiet)
    return [d for d in demos if d.success and not d.retried]


def cmd_eval(args: argparse.Namespace) -> dict:
    from peghole_learner.library import SkillLibrary

    if args.robot < 0 or not (0.0 < args.dwell_s <= 5.0):
        raise ValueError(f"--robot must be >= 0 and --dwell-s in (0, 5] s, got {args.robot} and {args.dwell_s}")
    if not math.isfinite(args.delta):
        raise ValueError(f"--delta must be a finite number of nats, got {args.delta}")
    library = SkillLibrary.load(args.library)
    familiar = _load(args.demos, args.teach, ["rect"], args.seed, args.quiet)
    unfamiliar = _load(args.unfamiliar_demos, args.teach, args.unfamiliar_shapes.split(","), args.seed, args.quiet)
    familiar, extra = [d for d in familiar if d.shape == "rect"], [d for d in familiar if d.shape != "rect"]
    unfamiliar += extra
    if not familiar:
        raise ValueError("no rectangle demonstrations to evaluate (give --demos DIR or --teach N)")
    config = EvalConfig(window=args.window, loglik_gate=not args.no_loglik_gate, delta=float(args.delta),
                        min_contact_samples=int(round(args.dwell_s / 0.02)))
    result = evaluate(library, familiar, unfamiliar, config)
    result["library"] = str(args.library)
    if args.robot:
        from peghole_learner.skills_cli import _progress

        shapes = ["rect"] + args.unfamiliar_shapes.split(",")
        bar = _progress(args.robot * len(shapes), "robot contacts", args.quiet)
        contacts = {shape: robot_first_contacts(shape, args.robot, args.seed, bar.update) for shape in shapes}
        bar.close()
        dwell = int(round(args.dwell_s / 0.02))
        result["robot_first_contact"] = evaluate_robot(library, contacts["rect"],
                                                       [c for s in shapes[1:] for c in contacts[s]], dwell, config)
    if not args.verbose_rows:
        result.pop("rows")
        result.pop("unfamiliar_rows")
        result.get("robot_first_contact", {}).pop("rows", None)
    if not args.json:
        print(f"direction accuracy {result['direction_accuracy']} on {result['familiar_demonstrations']} rectangle "
              f"demonstrations, familiar rate {result['familiar_rate']}, unfamiliar rate {result['unfamiliar_rate']} "
              f"on {result['unfamiliar_demonstrations']} others {result['unfamiliar_rate_per_shape']}, decision "
              f"latency median {result['decision_latency_samples_median']} samples")
        if "robot_first_contact" in result:
            r = result["robot_first_contact"]
            print(f"robot's own first contacts: direction accuracy {r['direction_accuracy']} on {r['contacts']}, "
                  f"familiar rate {r['familiar_rate']}, unfamiliar rate {r['unfamiliar_rate']} on "
                  f"{r['unfamiliar_contacts']} others, decided {r['decision_latency_samples']} samples after contact")
    return result


def add_parser(sub) -> None:
    group = sub.add_parser("classify", help="reaction classification: evaluate a library's HMMs and threshold model")
    csub = group.add_subparsers(dest="action", metavar="ACTION", required=True)
    ev = csub.add_parser("eval", help="direction accuracy, familiar / unfamiliar rates, decision latency",
                         description=__doc__.split("\n\n")[1])
    ev.add_argument("--library", required=True)
    ev.add_argument("--demos", nargs="*", default=[], help="held-out rectangle demonstrations (bag directories)")
    ev.add_argument("--unfamiliar-demos", nargs="*", default=[], help="demonstrations with other pegs (bag directories)")
    ev.add_argument("--teach", type=int, default=None, metavar="N",
                    help="also teach N demonstrations per direction in process: rect + --unfamiliar-shapes")
    ev.add_argument("--unfamiliar-shapes", default="triangle,star", help="shapes taught with --teach (default triangle,star)")
    ev.add_argument("--seed", type=int, default=21, help="seed of taught demonstrations (use another than the library's)")
    ev.add_argument("--robot", type=int, default=0, metavar="N",
                    help="also classify N of the robot's own first contacts per shape (in process, as the "
                    "'auto' goal decides: --dwell-s after contact; --seed seeds the starts)")
    ev.add_argument("--dwell-s", type=float, default=1.8,
                    help="'auto' dwell after first contact, for demonstrations and --robot (s; the executor's "
                    "dwell_s: settle + probe)")
    ev.add_argument("--window", type=int, default=50)
    ev.add_argument("--no-loglik-gate", action="store_true", help="the paper's TM decision only (no likelihood floor)")
    ev.add_argument("--delta", type=float, default=EvalConfig.delta,
                    help="familiar when the best skill's log-likelihood exceeds the TM's by more than this (nats; "
                    "the classifier's delta, default %(default)s): evaluate a threshold chosen on other data, "
                    "e.g. another seed's separability.best_delta_in_hindsight")
    ev.add_argument("--verbose-rows", action="store_true",
                    help="include every demonstration's (and with --robot every contact's) decision")
    ev.add_argument("--quiet", action="store_true")
    ev.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    ev.set_defaults(func=cmd_eval)
