"""Does a barrier schedule leave the Riccati optimiser a certificate of its own? (issue 11, engine revision 10)

Runs one reduction of the benchmark chain on the Riccati route and prints every stage of the path and
every ``riccati_certificate`` the optimiser tries (its value, or why it failed). The final analysis is
stopped where it would fall back to ``certified_bound_scaled`` (the SDP where it is affordable): that
is the case the revision-9 ``schedule: auto`` reached with ten parameters, whose SDP held 1.2 GB and
ran for over 20 minutes. Written to ``bench/results/schedule_certificate_<case>.txt`` by hand from
the printout (one run takes 6-30 minutes at n_rho = 10).

Run::

    nice -n 10 .venv/bin/python bench/bench_schedule_certificate.py 10 10 lft 4 fixed riccati auto
    nice -n 10 .venv/bin/python bench/bench_schedule_certificate.py 3 2 affine 1 auto auto newton-cg

Arguments: N, n_rho, structure, order, schedule, analysis, steps. ``fixed riccati`` is revision 9's
``schedule: auto`` where the path takes truncated Newton steps (the start analysed as ``auto`` does).
"""

from __future__ import annotations

import sys
import time

from lpv_reduction_ros.core import mass_spring_damper
from lpv_reduction_ros.core.errors import VerificationError
from lpv_reduction_ros.core.reduction import FixedStructureReductor, ReductionSettings
import lpv_reduction_ros.core.reduction.fixed_structure as fixed_structure
import lpv_reduction_ros.core.reduction.optimisers.riccati as riccati_optimiser


class FinalSDP(Exception):
    """Raised where the final analysis would run ``certified_bound_scaled``."""


def main(argv: list[str]) -> int:
    N, n_rho, structure, order, schedule, analysis, steps = (int(argv[0]), int(argv[1]), argv[2], int(argv[3]), argv[4],
                                                             argv[5], argv[6])
    original = riccati_optimiser.riccati_certificate

    def logged(*args, **kwargs):
        t = time.process_time()
        try:
            out = original(*args, **kwargs)
        except VerificationError as exc:
            print(f"  riccati_certificate FAILED: {exc}", flush=True)
            raise
        print(f"  riccati_certificate: {out[0]:.7g} (largest eigenvalue {out[1]:.2e}) {time.process_time() - t:.1f} s", flush=True)
        return out

    def no_sdp(*args, **kwargs):
        raise FinalSDP("the final analysis would run certified_bound_scaled (the SDP where affordable)")

    riccati_optimiser.riccati_certificate = logged
    fixed_structure.certified_bound_scaled = no_sdp
    G = mass_spring_damper(n_masses=N, n_rho=n_rho)
    t0, c0 = time.perf_counter(), time.process_time()

    def progress(it):
        print(f"  stage {it.stage} iterations {it.iteration} gamma {it.gamma:.7g} mu {it.mu:.1e} certified {it.certified} "
              f"t {time.perf_counter() - t0:.1f} s", flush=True)

    settings = ReductionSettings(structure=structure, method="riccati", maxit=60, schedule=schedule, analysis=analysis,
                                 steps=steps)
    print(f"N={N} n_rho={n_rho} {structure}{order} schedule={schedule} analysis={analysis} steps={steps}", flush=True)
    try:
        r = FixedStructureReductor(G).reduce(order, settings=settings, progress=progress)
        print("RESULT", r.bound.gamma, r.bound.solver.solver, r.bound.solver.status, r.synthesis.notes)
    except FinalSDP as exc:
        print("STOP", exc)
    print(f"wall {time.perf_counter() - t0:.1f} s, CPU {time.process_time() - c0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
