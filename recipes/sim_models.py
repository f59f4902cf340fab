"""Recipe: the two models trained on simulated towns, from the towns to the held-out scores.

``gspr/models/gspr-fast-cpu.pt`` is *v3* (six towns, relit training clouds, epoch 10 of 12) and the lidar-only
weights that ``recipes/real_lidar.py`` starts from are session 6's run *B* (v3's recipe on the lidar-only scenes,
epoch 12 of 12); ``docs/history.md`` has every run and figure behind them. This script is the shell transcript
that made them (docs/history.md, "Reproduce", until ``git show cacbc45:docs/history.md``) as code: the same
``gspr`` commands with the same settings, run in this process through the CLI's Python entry point
(``gspr.cli.app``), each printed as the ``gspr ...`` line it is.

Experiment layer: it uses the product (the ``gspr`` commands and the training split's validation) and nothing
imports it. Paths are relative to ``--root`` (the repository), as in the transcript: ``data/``, ``cache/``,
``runs/light/``.

    python recipes/sim_models.py sim                       # towns 1-6 (training), 7 (validation), 101, 100, 12-15
    python recipes/sim_models.py prepare                   # cache/train-fast-cpu, cache/train-lidar-only (768 each)
    python recipes/sim_models.py train  --model fast-cpu   # v3: runs/light/jitter-6towns (to 8 at 1 thread, 12 at 2)
    python recipes/sim_models.py train  --model lidar-only # B: runs/light/lidar-only-6towns (12 epochs at 1 thread)
    python recipes/sim_models.py select --model fast-cpu   # RULE below: RUN/select.json and RUN/selected.pt
    python recipes/sim_models.py eval   --model fast-cpu   # held out: RUN/heldout/sim-seed*/, RUN/heldout/pooled.md
    python recipes/sim_models.py all                       # every step above for both models, in that order
    python recipes/sim_models.py all --dry-run             # print every step and whether it is done; run nothing

Every step skips what is done and resumes what is not: a town whose ``dataset.json`` lists all its traversals
at full length is kept (a half-written one is simulated again with ``--overwrite``; a town is deterministic in
its seed); ``gspr prepare`` runs only while a window of the towns is missing from the cache (and fits only
those); ``gspr train`` is skipped once the stage's epoch file ``model-epN.pt`` exists, else it resumes from the
run's ``checkpoint.pt`` (the trainer takes exactly the steps an uninterrupted run would); ``select`` keeps each
candidate's scores in ``RUN/select.json`` and reuses town 7's reports; ``eval`` skips a town whose
``report.json`` exists.

RULE (docs/history.md, "Validation (selection)" and "Session 6"; docs/evaluation.md, "Lighting"): a candidate's
score is its top-1 hits at 9 m over the validation split (the held-out traversals ``train-s4/traversal_02`` and
``train-s4/traversal_04`` searched against the first traversal of towns 1-4, 41 queries, 4 pooling draws: what
``gspr gdg validate MODEL CACHE $V $T --pool-draws 4`` scores) plus the night/rain validation town 7 (``gspr eval
run --data data/val-s7``, 23 queries, never trained on): 64 queries. Candidates are the run's epochs 6-12; ties go
to the higher split AR@5, then the later epoch. The selected epoch file with 4 pooling draws (``gspr gdg
set-inference``) is the model. The training runs' own per-epoch validation (``history.json``, the ``val_recall``
of each epoch file) searched the first traversal of all six towns and is not the selection figure (v3's epoch 10
has 78.0 there, 82.9 on the split). Documented outcome: v3 epoch 10 with 56 of 64 (it replaced v2, 53), B epoch
12 with 54 of 64 (it replaced the lidar-only model before it, 46).

What the docs leave open, and what this script does there:
- v3 was trained to 8 epochs at ``--threads 1``, then resumed to 12 at ``--threads 2``; the transcript shows
  only the second command (the shipped file's ``train_config`` records threads 2; B's records 1). Both stages run
  here (the thread count only changes torch's reductions).
- v3's rule named no candidate range and no tie-break (its 56 was unique): the range of its table (6-12) and
  the tie-break of the later rules are used for both models.
- The transcript's commands name no ``--dataset``: the cache held exactly towns 1-6 when v3 and B ran (the shipped
  files' ``train_config.datasets`` is empty). When a cache here holds more towns (the ten-town run's 8-11 were
  fitted into ``cache/train-fast-cpu`` later), ``train`` passes ``--dataset`` for towns 1-6, which computes the
  same thing.
- The transcript's ``gspr eval`` and ``gspr eval-table`` are ``gspr eval run`` and ``gspr eval table`` now (the
  same options).
- Town 100's cache is ``cache/eval`` (the transcript's name, so an existing cache is reused); the others are
  ``cache/<town>``.
- B's scenes are not today's: the ``lidar-only`` preset left the prior's dome out from 2026-12-18 (after
  session 6), and the CLI has no switch to put it back, so the lidar-only half trains, selects and scores on
  scenes without the dome (as the shipped lidar-only.pt now runs). Its figures may differ from B's by more than a
  seed's spread; the fast-cpu half is unaffected.
- Towns 1, 2 and 100 were fitted before a fix to the fused SSIM gradient, and torch's multi-threaded reductions
  are not bit-reproducible: expect recall within a query or so, not the same weights.
- Shipping: ``select --model fast-cpu --ship`` also writes ``gspr/models/gspr-fast-cpu.pt``. The shipped
  ``lidar-only.pt`` is B's weights under the real-data inference settings of ``recipes/real_lidar.py`` (its
  ``ship``), so this recipe never writes it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

# as gspr/cli.py: idle OpenMP threads sleep instead of spinning (set before torch starts its OpenMP runtime)
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


# ---- the towns ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Town:
    name: str  # data/<name>
    seed: int
    traversals: int
    frames: int
    conditions: tuple[str, ...]

    @property
    def data(self) -> str:
        return f"data/{self.name}"

    def sim_args(self) -> list[str]:
        return ["sim", "--out", self.data, "--seed", str(self.seed), "--traversals", str(self.traversals),
                "--frames", str(self.frames), "--conditions", ",".join(self.conditions)]


NIGHT_RAIN = ("day_clear", "night", "rain", "rain", "night", "night")
TRAIN_TOWNS = (
    Town("train-s1", 1, 4, 50, ("day_clear", "day_overcast", "dusk", "fog")),
    Town("train-s2", 2, 4, 50, ("day_clear", "day_overcast", "dusk", "fog")),
    Town("train-s3", 3, 6, 50, ("day_clear", "day_overcast", "dusk", "fog", "day_clear", "dusk")),
    Town("train-s4", 4, 6, 50, ("day_overcast", "dusk", "fog", "day_clear", "fog", "day_overcast")),
    Town("train-s5", 5, 6, 50, ("dusk", "fog", "day_clear", "day_overcast", "dusk", "day_clear")),
    Town("train-s6", 6, 6, 50, ("day_clear", "fog", "day_overcast", "dusk", "day_overcast", "fog")),
)
VAL_TOWN = Town("val-s7", 7, 5, 60, ("day_clear", "night", "rain", "night", "rain"))
#: held out for both shipped models: towns 101 and 100, and towns 12-15 (made in session 7 as validation for
#: other runs, after both models were chosen; docs/history.md, "Session 7")
HELD_OUT = (
    Town("eval-s101", 101, 6, 80, NIGHT_RAIN),
    Town("eval-s100", 100, 3, 50, ("day_clear", "night", "rain")),
    *(Town(f"val-s{s}", s, 6, 80, NIGHT_RAIN) for s in (12, 13, 14, 15)),
)
TOWNS = (*TRAIN_TOWNS, VAL_TOWN, *HELD_OUT)
#: the order of the pooled table (docs/results/night-towns/pooled.md)
POOL_ORDER = (12, 13, 14, 15, 101, 100)

STRIDE = 2  # every second 3-frame window: 768 training windows
V = ("train-s4/traversal_02", "train-s4/traversal_04")  # the validation split's held-out traversals
T = ("train-s1", "train-s2", "train-s3", "train-s4")  # the split's database: the first traversal of these
SIX = tuple(t.name for t in TRAIN_TOWNS)
CANDIDATE_EPOCHS = tuple(range(6, 13))
POOL_DRAWS = 4


def held_out_cache(town: Town) -> str:
    return "cache/eval" if town.seed == 100 else f"cache/{town.name}"


# ---- the two models -------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Recipe:
    name: str
    cache: str  # training cache
    pipeline: str  # gspr prepare --preset
    run: str  # run directory
    stages: tuple[tuple[int, int], ...]  # (epochs, threads) of each gspr train command
    method: str  # gspr eval run method
    model_option: str  # gspr eval run's option naming the model file
    town7_out: str  # town 7's report of epoch N: this + N
    shipped: str | None  # what select --ship writes
    bar: int  # top-1 hits of 64 the model had to beat to be shipped
    documented_hits: dict[int, int]  # docs/history.md: hits of 64 by epoch
    documented_epoch: int
    documented_held_out: dict[int, tuple[int, int]]  # town seed: (top-1 hits, queries)
    caveat: str = ""  # printed with its prepare and train steps


RECIPES = {
    "fast-cpu": Recipe(
        name="fast-cpu", cache="cache/train-fast-cpu", pipeline="fast-cpu", run="runs/light/jitter-6towns",
        stages=((8, 1), (12, 2)), method="gspr", model_option="--model", town7_out="runs/light/val-s7/6towns-ep",
        shipped="gspr/models/gspr-fast-cpu.pt", bar=53,
        documented_hits={6: 51, 7: 47, 8: 50, 9: 54, 10: 56, 11: 53, 12: 53}, documented_epoch=10,
        documented_held_out={101: (28, 32), 100: (14, 15), 12: (27, 30), 13: (25, 27), 14: (23, 24), 15: (24, 24)},
    ),
    "lidar-only": Recipe(
        name="lidar-only", cache="cache/train-lidar-only", pipeline="lidar-only",
        run="runs/light/lidar-only-6towns", stages=((12, 1),), method="lidar-only", model_option="--lidar-model",
        town7_out="runs/light/val-s7/lidar-ep", shipped=None, bar=46,
        documented_hits={6: 47, 7: 43, 8: 46, 9: 48, 10: 48, 11: 50, 12: 54}, documented_epoch=12,
        documented_held_out={101: (26, 32), 100: (14, 15), 12: (28, 30), 13: (25, 27), 14: (23, 24), 15: (21, 24)},
        caveat="note: today's lidar-only preset has no dome; run B's scenes had one (see the module docstring)",
    ),
}


def train_args(r: Recipe, epochs: int, threads: int, datasets: tuple[str, ...] = ()) -> list[str]:
    """The transcript's ``gspr train`` (v3's command with B's cache and run for the lidar-only model)."""
    args = ["train", r.cache, r.run, "--network", "fast-cpu", "--epochs", str(epochs), "--tuples-per-epoch", "300",
            "--lr", "3e-5", "--positive", "best", "--augment-light"]
    for v in V:
        args += ["--val-traversal", v]
    for d in datasets:
        args += ["--dataset", d]
    return args + ["--threads", str(threads), "--seed", "0", "--keep-epochs"]


# ---- running and printing -------------------------------------------------------------------------------------

class Steps:
    """Prints each step; runs it unless ``dry_run``."""

    def __init__(self, dry_run: bool):
        self.dry_run = dry_run

    @staticmethod
    def header(text: str) -> None:
        print(f"\n== {text} ==", flush=True)

    @staticmethod
    def note(text: str) -> None:
        print(f"   {text}", flush=True)

    def skip(self, args: list[str], why: str) -> None:
        print(f"   done ({why}): {command_line(args)}", flush=True)

    def gspr(self, args: list[str]) -> None:
        """``gspr ARGS``, in this process."""
        print(f" $ {command_line(args)}", flush=True)
        if self.dry_run:
            return
        code = call_cli(args)
        if code:
            raise SystemExit(f"failed with status {code}: {command_line(args)}")

    def computed(self, what: str, equivalent: list[str]) -> bool:
        """A step computed here with the library; prints the command it is equivalent to. True: run it."""
        print(f" $ {command_line(equivalent)}   # {what}", flush=True)
        return not self.dry_run


def command_line(args: list[str]) -> str:
    return "gspr " + shlex.join(str(a) for a in args)


def call_cli(args: list[str]) -> int:
    """``gspr ARGS`` through the CLI's Python entry point; its exit status. ``sys.argv`` is set for the call, so
    that ``gspr eval run`` records this command in its report."""
    import typer

    from gspr.cli import app

    saved, sys.argv = sys.argv, ["gspr", *map(str, args)]
    try:
        return app([str(a) for a in args], prog_name="gspr", standalone_mode=False) or 0
    except typer.Abort:
        return 1
    except Exception as exc:
        if not (hasattr(exc, "show") and hasattr(exc, "exit_code")):  # not a usage error (click's ClickException)
            raise
        exc.show()
        return exc.exit_code
    finally:
        sys.argv = saved


# ---- sim ------------------------------------------------------------------------------------------------------

def town_state(town: Town) -> str:
    """'done', 'partial' (dataset.json lists fewer or shorter traversals) or 'missing'."""
    root = Path(town.data)
    if not root.is_dir() or not any(root.iterdir()):
        return "missing"
    manifest = root / "dataset.json"
    if not manifest.is_file():
        raise SystemExit(f"{root} is not empty and holds no dataset.json (an interrupted gspr sim before its first "
                         f"traversal?): remove it and rerun")
    doc = json.loads(manifest.read_text())
    cfg = doc.get("meta", {}).get("config", {})
    have = (cfg.get("seed"), cfg.get("traversals"), cfg.get("frames"),
            tuple(cfg.get("traversal", {}).get("conditions", ())))
    want = (town.seed, town.traversals, town.frames, town.conditions)
    if have != want:
        raise SystemExit(f"{root} holds another town (seed, traversals, frames, conditions {have}; this recipe "
                         f"needs {want}): move it away and rerun")
    complete = len(doc.get("traversals", [])) == town.traversals and all(
        t.get("frames") == town.frames for t in doc["traversals"])
    return "done" if complete else "partial"


def cmd_sim(args, steps: Steps) -> None:
    steps.header("sim: the simulated towns (training 1-6, validation 7, held out 101, 100, 12-15)")
    for town in TOWNS:
        state = town_state(town)
        if state == "done":
            steps.skip(town.sim_args(), f"{town.data}/dataset.json lists {town.traversals} x {town.frames} frames")
        elif state == "partial":
            steps.note(f"{town.data} is half written: simulated again")
            steps.gspr(town.sim_args() + ["--overwrite"])
        else:
            steps.gspr(town.sim_args())


# ---- prepare --------------------------------------------------------------------------------------------------

def missing_windows(towns: tuple[Town, ...], cache: str) -> int | None:
    """How many of the towns' training windows ``cache`` lacks; None while a town is not simulated yet."""
    if any(town_state(t) != "done" for t in towns):
        return None
    from gspr.gdg.cache import SceneCache
    from gspr.prepare import window_jobs

    jobs = window_jobs([Path(t.data) for t in towns], 3, STRIDE)
    if not (Path(cache) / "cache.json").is_file():
        return len(jobs)
    held = SceneCache.open(cache)
    return sum(j.key not in held for j in jobs)


def prepare_args(r: Recipe) -> list[str]:
    args = ["prepare"]
    for town in TRAIN_TOWNS:
        args += ["--data", town.data]
    args += ["--cache", r.cache, "--stride", str(STRIDE)]
    return args + (["--preset", r.pipeline] if r.pipeline != "fast-cpu" else [])


def cmd_prepare(args, steps: Steps) -> None:
    for r in selected_recipes(args):
        steps.header(f"prepare {r.name}: {r.cache}, towns 1-6, every second window (768)")
        if r.caveat:
            steps.note(r.caveat)
        missing = missing_windows(TRAIN_TOWNS, r.cache)
        if missing == 0:
            steps.skip(prepare_args(r), f"{r.cache} holds every window")
            continue
        if missing is None:
            steps.note("(the towns are not all simulated yet)")
        else:
            steps.note(f"{missing} windows to fit")
        steps.gspr(prepare_args(r))


# ---- train ----------------------------------------------------------------------------------------------------

def cache_datasets(cache: str) -> set[str] | None:
    if not (Path(cache) / "cache.json").is_file():
        return None
    from gspr.gdg.cache import SceneCache

    return {e.dataset for e in SceneCache.open(cache).entries()}


def cmd_train(args, steps: Steps) -> None:
    r = RECIPES[args.model]
    steps.header(f"train {r.name}: {r.run} (" + ", then ".join(f"to epoch {e} at {t} thread{'s' * (t > 1)}"
                                                             for e, t in r.stages) + ")")
    if r.caveat:
        steps.note(r.caveat)
    held = cache_datasets(r.cache)
    datasets: tuple[str, ...] = ()
    if held is not None and held != set(SIX):
        if not set(SIX) <= held:
            message = f"{r.cache} lacks towns {sorted(set(SIX) - held)}: run prepare first"
            if not steps.dry_run:
                raise SystemExit(message)
            steps.note(message)
        else:
            datasets = SIX
            steps.note(f"{r.cache} also holds {sorted(held - set(SIX))}: --dataset keeps the run on towns 1-6 "
                       f"(the cache held only those when the run was made)")
    run = Path(r.run)
    for epochs, threads in r.stages:
        command = train_args(r, epochs, threads, datasets)
        if (run / f"model-ep{epochs}.pt").is_file():
            steps.skip(command, f"{run}/model-ep{epochs}.pt exists")
            continue
        if (run / "checkpoint.pt").is_file():
            steps.note(f"resumes {run}/checkpoint.pt")
        steps.gspr(command)


# ---- select ---------------------------------------------------------------------------------------------------

class SplitValidation:
    """The validation split as ``gspr gdg validate ... $V $T`` builds it, once for every candidate."""

    def __init__(self, cache: str):
        from gspr.gdg.cache import SceneCache
        from gspr.gdg.train import TrainConfig, Validation

        self.validation = Validation(SceneCache.open(cache), TrainConfig(val_traversals=V, datasets=T,
                                                                         val_database="first", progress=False))
        db, radius = self.validation.database(), self.validation.config.val_radius_m
        self.queries = sum(any(d.dataset == q.dataset and math.hypot(d.x - q.x, d.y - q.y) <= radius for d in db)
                           for q in self.validation.val_entries)

    def score(self, model_path: Path) -> dict:
        from gspr.gdg.checkpoint import load_model

        model = load_model(model_path).with_settings(pool_draws=POOL_DRAWS)
        recall = self.validation.recall(model)
        if not self.queries:
            raise SystemExit("the validation split has no findable query: is the cache the six training towns?")
        return {"queries": self.queries, "top1": round(recall[1] * self.queries / 100),
                **{f"ar@{n}": round(v, 1) for n, v in recall.items()}}


def stamp(path: Path) -> list[int] | None:
    """A model file's size and modification time: a score recorded for another file of that name is redone."""
    return [path.stat().st_size, path.stat().st_mtime_ns] if path.is_file() else None


def newer(path: Path, than: Path) -> bool:
    """``path`` exists and was written after ``than`` (or ``than`` is not there to compare)."""
    return path.is_file() and (not than.is_file() or path.stat().st_mtime_ns >= than.stat().st_mtime_ns)


def report_current(report_dir: Path, model: Path) -> bool:
    """``report_dir`` holds a report written after ``model`` (a report of an older file of that name is redone)."""
    return newer(report_dir / "report.json", model)


def report_scores(report_dir: Path, model_path: str) -> dict:
    """Top-1 hits and AR@N at 9 m of the one method of a ``gspr eval run`` report."""
    report = json.loads((report_dir / "report.json").read_text())
    if model_path not in report.get("command", ""):
        raise SystemExit(f"{report_dir}/report.json was made by `{report.get('command')}`, not for {model_path}: "
                         f"move it away and rerun")
    method = report["methods"][0]
    queries = int(method["queries_with_match"]["9"])
    ranks = method.get("first_hit_rank", {}).get("9")
    recall = method["recall"]["9"]
    top1 = sum(1 for k in ranks if k == 0) if ranks is not None else round(recall["1"] * queries / 100)
    return {"queries": queries, "top1": top1, **{f"ar@{n}": round(recall[str(n)], 1) for n in (1, 5, 10)}}


def town7_args(r: Recipe, n: int) -> list[str]:
    return ["eval", "run", "--data", VAL_TOWN.data, "--cache", f"cache/{VAL_TOWN.name}", "--out", f"{r.town7_out}{n}",
            "--methods", r.method, r.model_option, f"{r.run}/model-ep{n}.pt"]


def validate_args(r: Recipe, n: int) -> list[str]:
    args = ["gdg", "validate", f"{r.run}/model-ep{n}.pt", r.cache]
    for v in V:
        args += ["--val-traversal", v]
    for d in T:
        args += ["--dataset", d]
    return args + ["--pool-draws", str(POOL_DRAWS)]


def choose(scores: dict[int, dict]) -> int:
    """RULE: the most top-1 hits over the split and town 7; ties: the higher split AR@5, then the later epoch."""
    return max(scores, key=lambda n: (scores[n]["split"]["top1"] + scores[n]["town7"]["top1"],
                                      scores[n]["split"]["ar@5"], n))


def cmd_select(args, steps: Steps) -> None:
    r = RECIPES[args.model]
    run = Path(r.run)
    steps.header(f"select {r.name}: epochs {CANDIDATE_EPOCHS[0]}-{CANDIDATE_EPOCHS[-1]} of {r.run} by top-1 hits "
                 f"over the validation split (41 q) and town 7 (23 q)")
    missing = [n for n in CANDIDATE_EPOCHS if not (run / f"model-ep{n}.pt").is_file()]
    if missing and not steps.dry_run:
        raise SystemExit(f"{r.run} has no epoch files {missing}: run train --model {r.name} first")
    record_path = run / "select.json"
    record = json.loads(record_path.read_text()) if record_path.is_file() else {}
    scores: dict[int, dict] = {int(k): v for k, v in record.get("candidates", {}).items()}
    split = None
    for n in CANDIDATE_EPOCHS:
        model = run / f"model-ep{n}.pt"
        entry = scores.setdefault(n, {})
        if entry.get("file") != stamp(model):
            entry.clear()
        if "split" in entry:
            steps.skip(validate_args(r, n), f"{record_path}: {entry['split']['top1']} of {entry['split']['queries']}")
        elif steps.computed("computed here, as that command does", validate_args(r, n)):
            split = split or SplitValidation(r.cache)
            entry.update(file=stamp(model), split=split.score(model))
        out = Path(f"{r.town7_out}{n}")
        if report_current(out, model):
            steps.skip(town7_args(r, n), f"{out}/report.json exists")
        else:
            steps.gspr(town7_args(r, n))
        if not steps.dry_run:
            entry["town7"] = report_scores(out, str(model))
            entry["hits"] = entry["split"]["top1"] + entry["town7"]["top1"]
            entry["of"] = entry["split"]["queries"] + entry["town7"]["queries"]
            record["candidates"] = {str(k): v for k, v in sorted(scores.items()) if v}
            record_path.write_text(json.dumps(record, indent=1) + "\n")
            steps.note(f"epoch {n}: {entry['hits']} of {entry['of']} (split {entry['split']['top1']}, town 7 "
                       f"{entry['town7']['top1']}; docs/history.md {r.documented_hits[n]} of 64)")
    selected = run / "selected.pt"
    if steps.dry_run:
        steps.note("then the epoch with the most hits (ties: split AR@5, then the later epoch), with 4 draws:")
        steps.gspr(["gdg", "set-inference", f"{r.run}/model-epN.pt", str(selected), "--pool-draws", str(POOL_DRAWS)])
        if args.ship:
            ship(r, steps, "N")
        return
    best = choose(scores)
    record.update(selected_epoch=best, hits=scores[best]["hits"], of=scores[best]["of"], bar=r.bar,
                  meets_bar=scores[best]["hits"] > r.bar,
                  documented={"epoch": r.documented_epoch, "hits": r.documented_hits[r.documented_epoch]})
    verdict = "beats" if record["meets_bar"] else "does not beat"
    steps.note(f"selected: epoch {best}, {scores[best]['hits']} of {scores[best]['of']} (docs/history.md: epoch "
               f"{r.documented_epoch}, {r.documented_hits[r.documented_epoch]} of 64); it {verdict} the {r.bar} "
               f"hits it had to beat to be shipped")
    chosen = run / f"model-ep{best}.pt"
    command = ["gdg", "set-inference", str(chosen), str(selected), "--pool-draws", str(POOL_DRAWS)]
    if record.get("selected_file_epoch") == best and newer(selected, chosen):
        steps.skip(command, f"{selected} is epoch {best}")
    else:
        steps.gspr(command)
    record["selected_file_epoch"] = best
    record_path.write_text(json.dumps(record, indent=1) + "\n")
    if args.ship:
        ship(r, steps, str(best))


def ship(r: Recipe, steps: Steps, epoch: str) -> None:
    if r.shipped is None:
        raise SystemExit("the shipped lidar-only.pt is these weights under recipes/real_lidar.py's inference "
                         "settings (its ship step); this recipe does not write it")
    steps.gspr(["gdg", "set-inference", f"{r.run}/model-ep{epoch}.pt", r.shipped, "--pool-draws", str(POOL_DRAWS)])


# ---- eval -----------------------------------------------------------------------------------------------------

def held_out_dir(r: Recipe, town: Town) -> Path:
    return Path(r.run) / "heldout" / f"sim-seed{town.seed}"


def held_out_args(r: Recipe, town: Town) -> list[str]:
    """The held-out town's ``gspr eval`` of docs/history.md (now ``gspr eval run``), for this model only
    (``--workers 1`` as the session-7 towns were run; workers do not change the scores)."""
    args = ["eval", "run", "--data", town.data, "--cache", held_out_cache(town), "--out", str(held_out_dir(r, town)),
            "--methods", r.method, r.model_option, f"{r.run}/selected.pt"]
    return args + (["--workers", "1"] if town.seed in (12, 13, 14, 15) else [])


def cmd_eval(args, steps: Steps) -> None:
    r = RECIPES[args.model]
    steps.header(f"eval {r.name}: {r.run}/selected.pt on the held-out towns 101, 100, 12-15")
    if not steps.dry_run and not (Path(r.run) / "selected.pt").is_file():
        raise SystemExit(f"{r.run}/selected.pt is missing: run select --model {r.name} first")
    for town in HELD_OUT:
        out = held_out_dir(r, town)
        if report_current(out, Path(r.run) / "selected.pt"):
            steps.skip(held_out_args(r, town), f"{out}/report.json exists")
        else:
            steps.gspr(held_out_args(r, town))
        if not steps.dry_run:
            got = report_scores(out, f"{r.run}/selected.pt")
            hits, queries = r.documented_held_out[town.seed]
            steps.note(f"town {town.seed}: {got['top1']} of {got['queries']} top-1 (AR@1 / 5 / 10 {got['ar@1']} / "
                       f"{got['ar@5']} / {got['ar@10']}); docs: {hits} of {queries}")
    by_seed = {t.seed: t for t in HELD_OUT}
    reports = [str(held_out_dir(r, by_seed[s])) for s in POOL_ORDER]
    pooled = Path(r.run) / "heldout" / "pooled.md"
    table = ["eval", "table", *reports, "--pool", "--out", str(pooled), "--title",
             f"Six night/rain towns never trained on, pooled ({r.name}, this recipe)"]
    newest = max((Path(p) / "report.json").stat().st_mtime if (Path(p) / "report.json").is_file() else math.inf
                 for p in reports)
    if pooled.is_file() and pooled.stat().st_mtime >= newest:
        steps.skip(table, f"{pooled} is newer than its reports")
    else:
        steps.gspr(table)


# ---- all ------------------------------------------------------------------------------------------------------

def selected_recipes(args) -> list[Recipe]:
    return [RECIPES[args.model]] if getattr(args, "model", None) else list(RECIPES.values())


def cmd_all(args, steps: Steps) -> None:
    cmd_sim(args, steps)
    cmd_prepare(argparse.Namespace(model=None), steps)
    for name in RECIPES:
        model_args = argparse.Namespace(model=name, ship=False)
        cmd_train(model_args, steps)
        cmd_select(model_args, steps)
        cmd_eval(model_args, steps)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--dry-run", action="store_true", help="print every step (and whether it is done), run none")
    common.add_argument("--root", default=str(REPO), help="directory that data/, cache/ and runs/ are relative to")
    helps = {"sim": "simulate the towns", "prepare": "fit the training windows into the two caches",
             "train": "the training run(s) of a model", "select": "score the candidate epochs and pick one by RULE",
             "eval": "the selected model on the held-out towns", "all": "every step, both models"}
    for name, text in helps.items():
        s = sub.add_parser(name, parents=[common], help=text)
        if name in ("prepare", "train", "select", "eval"):
            s.add_argument("--model", choices=sorted(RECIPES), required=name != "prepare",
                           help="fast-cpu (gspr-fast-cpu.pt, v3) or lidar-only (session 6's run B)")
    sub.choices["select"].add_argument("--ship", action="store_true",
                                       help="also write the selected epoch as gspr/models/gspr-fast-cpu.pt")
    args = p.parse_args(argv)
    os.chdir(args.root)
    if args.dry_run:
        print(f"dry run in {args.root}: nothing is run", flush=True)
    commands = {"sim": cmd_sim, "prepare": cmd_prepare, "train": cmd_train, "select": cmd_select, "eval": cmd_eval,
                "all": cmd_all}
    commands[args.cmd](args, Steps(args.dry_run))


if __name__ == "__main__":
    main()
