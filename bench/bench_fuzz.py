"""Fuzzing the document loader, the controller node's validator and the config loaders (issue 13); prints and writes a report.

The cases are those of the fuzz suite (test/fuzz_cases.py) with a larger budget: arbitrary text and
bytes, mutated valid documents (a field replaced by any JSON value, deleted, duplicated, nested
deeply, a huge integer, truncated; half of them with a recomputed content hash), and the hostile
documents of issue 13; for the config loaders (test/fuzz_config_cases.py: reduction, synthesis and demo
configs, node parameter files) arbitrary text and mutated bundled configs (a value replaced by any
YAML value, deleted, an unknown or duplicate key, an alias, deep nesting, a huge integer, NaN,
truncated). For every case and target it records the verdict and:

- typed errors (DocumentError; for configs any LPVError, e.g. ConfigError) and untyped exceptions (goal 0);
- hangs: cases over 10 s (an interval timer interrupts them; goal 0);
- peak memory: the peak resident size of the process during one case above its size before the case
  (Linux: ``VmHWM`` of /proc/self/status, reset before each case through /proc/self/clear_refs),
  over 500 MB (goal 0); tracemalloc, the fallback where that is not available, slows parsing tenfold;
- bad data accepted: an accepted document that breaks a rule of the format or of the loop, re-checked
  without the validator's code (fuzz_cases.accepted_is_valid, fuzz_config_cases.accepted_config_is_valid;
  goal 0).

Usage: ``.venv/bin/python bench/bench_fuzz.py [--cases N] [--config-cases M] [--seed S]``; writes
``bench/results/fuzz.json`` and ``bench/results/fuzz.md``. The load average is recorded with the
timings (the machine is shared).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import sys
import time
import tracemalloc
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "test"))

from hypothesis import HealthCheck, given, seed, settings  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from fuzz_cases import (CONTROLLER_BASES, TARGETS, accepted_is_valid, classify, issue_cases,  # noqa: E402
                        mutated_documents, texts)
from fuzz_config_cases import (CONFIG_TARGETS, accepted_config_is_valid, classify_config, config_texts,  # noqa: E402
                               mutated_configs)

HANG_S = 10.0
MEMORY_LIMIT = 500 * 2 ** 20
RESULTS = REPO / "bench" / "results"


def _rss_kb(field: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return 0


class PeakMemory:
    """Peak resident memory of one case above the resident size at its start (bytes)."""

    def __init__(self) -> None:
        try:
            with open("/proc/self/clear_refs", "w") as fh:
                fh.write("5")
            self.method = "VmHWM"
        except OSError:
            tracemalloc.start()
            self.method = "tracemalloc"

    def start(self) -> None:
        if self.method == "VmHWM":
            with open("/proc/self/clear_refs", "w") as fh:
                fh.write("5")  # resets the peak resident size to the current one
            self.base = _rss_kb("VmRSS")
        else:
            tracemalloc.reset_peak()

    def peak(self) -> int:
        if self.method == "VmHWM":
            return max(0, _rss_kb("VmHWM") - self.base) * 1024
        return tracemalloc.get_traced_memory()[1]


MEMORY = PeakMemory()


class Hang(Exception):
    """Raised by the interval timer inside a case that runs longer than HANG_S."""


def _alarm(signum, frame):
    raise Hang()


class Tally:
    """The counts of one (target, source) pair."""

    def __init__(self, target: str, source: str, *, config: bool = False) -> None:
        self.target, self.source, self.config = target, source, config
        self.cases = self.accepted = self.typed = self.untyped = self.hangs = self.memory = self.bad = 0
        self.slowest = 0.0
        self.peak = 0
        self.examples: list[str] = []

    def run(self, text) -> None:
        self.cases += 1
        MEMORY.start()
        t0 = time.perf_counter()
        signal.setitimer(signal.ITIMER_REAL, HANG_S)
        try:
            if self.config:
                verdict, result = classify_config(CONFIG_TARGETS[self.target], text)
                broken = accepted_config_is_valid(self.target, text, result) if verdict == "accepted" else ""
            else:
                verdict, result = classify(TARGETS[self.target], text)
                broken = accepted_is_valid(self.target, text, result) if verdict == "accepted" else ""
        except Hang:
            verdict, result, broken = "hang", None, ""
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
        elapsed = time.perf_counter() - t0
        peak = MEMORY.peak()
        self.slowest = max(self.slowest, elapsed)
        self.peak = max(self.peak, peak)
        self.memory += peak > MEMORY_LIMIT
        if verdict == "hang" or elapsed > HANG_S:
            self.hangs += 1
            self._example(f"hang ({elapsed:.1f} s): {text[:120]!r}")
        elif verdict == "accepted":
            self.accepted += 1
            if broken:
                self.bad += 1
                self._example(f"bad data accepted ({broken}): {text[:120]!r}")
        elif verdict == "typed":
            self.typed += 1
        else:
            self.untyped += 1
            self._example(f"untyped {type(result).__name__}: {result}: {text[:120]!r}")

    def _example(self, text: str) -> None:
        if len(self.examples) < 5:
            self.examples.append(text)

    def row(self) -> dict:
        return {"target": self.target, "source": self.source, "cases": self.cases, "accepted": self.accepted,
                "typed_errors": self.typed, "untyped_exceptions": self.untyped, "hangs_over_10s": self.hangs,
                "peak_memory_over_500MB": self.memory, "bad_data_accepted": self.bad,
                "slowest_case_s": round(self.slowest, 3), "largest_peak_MB": round(self.peak / 2 ** 20, 1),
                "examples": self.examples}


def fuzz(tally: Tally, strategy, n: int, rng_seed: int) -> None:
    @seed(rng_seed)
    @settings(max_examples=n, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(case=strategy)
    def body(case):
        tally.run(case[1] if isinstance(case, tuple) else case)

    body()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=5000, help="generated cases per target and source")
    parser.add_argument("--config-cases", type=int, default=1000, help="generated cases per config target and source")
    parser.add_argument("--seed", type=int, default=13)
    args = parser.parse_args()
    threadpool_limits(limits=1, user_api="blas")
    signal.signal(signal.SIGALRM, _alarm)
    load_start = os.getloadavg()
    t0 = time.perf_counter()
    tallies = []
    for target in TARGETS:
        for source, strategy in (("arbitrary text and bytes", texts()),
                                 ("mutated documents", mutated_documents(CONTROLLER_BASES) if target ==
                                  "controller validator" else mutated_documents())):
            tally = Tally(target, source)
            fuzz(tally, strategy, args.cases, args.seed)
            tallies.append(tally)
            print(f"{target:22s} {source:26s} {tally.cases:6d} cases: {tally.typed} typed, {tally.untyped} "
                  f"untyped, {tally.hangs} hangs, {tally.memory} > 500 MB, {tally.bad} bad accepted "
                  f"(slowest {tally.slowest:.2f} s, peak {tally.peak / 2 ** 20:.1f} MB)", flush=True)
        tally = Tally(target, "issue 13 cases")
        for text in issue_cases().values():
            tally.run(text)
        tallies.append(tally)
        print(f"{target:22s} {'issue 13 cases':26s} {tally.cases:6d} cases: {tally.typed} typed, {tally.untyped} "
              f"untyped, {tally.hangs} hangs, {tally.memory} > 500 MB, {tally.bad} bad accepted "
              f"(slowest {tally.slowest:.2f} s, peak {tally.peak / 2 ** 20:.1f} MB)", flush=True)
    for target in CONFIG_TARGETS:
        for source, strategy in (("arbitrary text and bytes", config_texts()), ("mutated configs", mutated_configs(target))):
            tally = Tally(target, source, config=True)
            fuzz(tally, strategy, args.config_cases, args.seed)
            tallies.append(tally)
            print(f"{target:22s} {source:26s} {tally.cases:6d} cases: {tally.typed} typed, {tally.untyped} "
                  f"untyped, {tally.hangs} hangs, {tally.memory} > 500 MB, {tally.bad} bad accepted "
                  f"(slowest {tally.slowest:.2f} s, peak {tally.peak / 2 ** 20:.1f} MB)", flush=True)
    wall = time.perf_counter() - t0
    rows = [t.row() for t in tallies]
    totals = {k: sum(r[k] for r in rows) for k in ("cases", "accepted", "typed_errors", "untyped_exceptions",
                                                 "hangs_over_10s", "peak_memory_over_500MB", "bad_data_accepted")}
    report = {"bench": "bench/bench_fuzz.py", "cases_per_target_and_source": args.cases,
              "cases_per_config_target_and_source": args.config_cases, "seed": args.seed,
              "wall_time_s": round(wall, 1), "load_average_start": [round(x, 2) for x in load_start],
              "load_average_end": [round(x, 2) for x in os.getloadavg()],
              "max_resident_MB": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
              "memory_method": MEMORY.method,
              "totals": totals, "rows": rows}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "fuzz.json").write_text(json.dumps(report, indent=1) + "\n")
    lines = ["# Fuzzing the document loader, the controller validator and the config loaders", "",
             f"`bench/bench_fuzz.py --cases {args.cases} --config-cases {args.config_cases} --seed {args.seed}` "
             "(cases from test/fuzz_cases.py and test/fuzz_config_cases.py); "
             f"{wall:.0f} s wall, load average {load_start[0]:.2f} at start, {os.getloadavg()[0]:.2f} at end, "
             f"process peak resident {report['max_resident_MB']:.0f} MB, per-case peak by {MEMORY.method}. "
             "Goals: 0 untyped, 0 hangs over 10 s, 0 cases over 500 MB, 0 bad data accepted.", "",
             "| target | source | cases | accepted | typed errors | untyped | hangs > 10 s | > 500 MB | "
             "bad accepted | slowest case [s] | largest peak [MB] |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['target']} | {r['source']} | {r['cases']} | {r['accepted']} | {r['typed_errors']} | "
                     f"{r['untyped_exceptions']} | {r['hangs_over_10s']} | {r['peak_memory_over_500MB']} | "
                     f"{r['bad_data_accepted']} | {r['slowest_case_s']} | {r['largest_peak_MB']} |")
    t = totals
    lines.append(f"| **all** | | {t['cases']} | {t['accepted']} | {t['typed_errors']} | {t['untyped_exceptions']} | "
                 f"{t['hangs_over_10s']} | {t['peak_memory_over_500MB']} | {t['bad_data_accepted']} | | |")
    examples = [e for r in rows for e in r["examples"]]
    if examples:
        lines += ["", "Examples of failures:", ""] + [f"- {e}" for e in examples]
    lines += ["", "The largest peaks and slowest cases are the issue's 64 MB (white space) and 4 MB (nx = 10^6 "
              "with empty rows) documents: the text itself and its parse, refused before any matrix is "
              "allocated. A config case writes the text to a file and reads it as the tools and nodes do "
              "(the demo config: also the parameter, reduction and synthesis files it names); \"accepted\" "
              "config cases are mostly mutations of values the settings allow (another valid number, a "
              "deleted optional key).", ""]
    (RESULTS / "fuzz.md").write_text("\n".join(lines))
    print(f"wrote {RESULTS / 'fuzz.md'} and fuzz.json ({wall:.0f} s)")
    bad = t["untyped_exceptions"] + t["hangs_over_10s"] + t["peak_memory_over_500MB"] + t["bad_data_accepted"]
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
