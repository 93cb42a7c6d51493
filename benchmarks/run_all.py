"""Run every benchmark and write ``benchmarks/results/summary.md``, the table the docs and the README quote.

``python -m benchmarks.run_all`` (all, several minutes on 2 cores) or ``--summary-only`` to rebuild
the table from the existing ``results/*.json``.
"""

from __future__ import annotations

import argparse
import json

from benchmarks.harness import RESULTS_DIR


def _load(name):
    path = RESULTS_DIR / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def summary() -> str:
    solve, policy, lmdp, post = (_load(n) for n in ("solve", "policy", "lmdp", "posterior"))
    lines = []
    # each file's own machine: the files are rerun one at a time, not always on the same machine
    runs = [(n, d) for n, d in (("solve", solve), ("policy", policy), ("lmdp", lmdp), ("posterior", post)) if d]
    m = runs[0][1]["machine"]
    lines.append(f"Python {m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, CasADi {m['casadi']}. "
                 "Machines and dates: "
                 + ", ".join(f"{n} {d['date'][:10]} ({d['machine']['cpu']}, {d['machine']['cores']} cores)"
                             for n, d in runs)
                 + ".\n")
    lines.append("| quantity | ours | paper |")
    lines.append("|---|---|---|")
    if solve:
        r = solve["results"]
        rs = r["random_starts"]
        lines.append(f"| oscillator, random starts reaching the cycle (N=150, T=7.5) | {rs['converged']} of "
                     f"{len(rs['seeds'])}, cost spread {rs['relative_cost_spread']:.1e} relative "
                     f"(without continuation: {rs['without_continuation_reach_cycle']} of {len(rs['seeds'])}) | 15 of 15 |")
        lines.append(f"| median solve from a random start, functions built | {1e3 * r['solve']['median_solve_s']:.1f} ms "
                     f"(+ posterior and gains {1e3 * r['solve']['median_posterior_s']:.1f} ms) | 300 ms |")
        lines.append(f"| one-time build of the ring's CasADi functions | {1e3 * r['build_s']['median_s']:.1f} ms | - |")
        lines.append(f"| Hessian size, nonzeros | {r['hessian']['shape'][0]} x {r['hessian']['shape'][1]}, "
                     f"{r['hessian']['nnz']} | 300 x 300, 1800 |")
        h = r["hessians"]
        for key, label in (("newton_exact", "Newton, exact Hessian"), ("newton_gauss_newton", "Newton, Gauss-Newton"),
                           ("ipopt_exact", "Ipopt, exact Hessian"),
                           ("newton_exact_singular_noise", "Newton-SQP, exact singular noise"),
                           ("ipopt_exact_singular_noise", "Ipopt, exact singular noise")):
            if key in h:
                v = h[key]
                lines.append(f"| {label}: converged, median iterations, median solve | {v['converged']}/"
                             f"{len(rs['seeds'])}, {v['median_iterations']:.0f}, {1e3 * v['median_solve_s']:.1f} ms | "
                             + ("U term 'significantly improved convergence'" if key == "newton_gauss_newton" else "-") + " |")
        err = r["convergence"]["final_stage_error_sequence"]
        lines.append("| final-stage error max abs(X_k - X*), seed 3 | " + ", ".join(f"{e:.1e}" for e in err)
                     + " | quadratic at the end |")
    if policy:
        p = policy["results"]
        lines.append(f"| grid optimum, average cost rate (201 x 201, h = {p['h']:g}) | {p['grid_optimum']:.4f} | (Fig. 2d) |")
        for row in p["rows"]:
            pct = f" ({100 * row['vs_grid_optimum']:+.1f}%)" if "vs_grid_optimum" in row else ""
            lines.append(f"| closed loop: {row['policy']}, {row['gains']} gains ({p['rollouts']} x {p['steps']} steps) | "
                         f"{row['rate']:.4f} +- {row['stderr']:.4f}{pct} | - |")
        for c in p.get("paired_comparisons", []):
            lines.append(f"| paired difference (same noise): {c['a'][0]}/{c['a'][1]} minus {c['b'][0]}/{c['b'][1]} | "
                         f"{c['mean_difference']:+.4f} +- {c['stderr']:.4f} | - |")
    if lmdp:
        g = lmdp["results"]
        lines.append(f"| grid LMDP 201 x 201: median total (build, eigen) | {g['median_total_s']:.2f} s "
                     f"({g['median_build_s']:.2f}, {g['median_eig_s']:.2f}), {g['nnz']} nonzeros | 86 s, 1.2e6 nonzeros |")
    if post:
        q = post["results"]["sweep"]
        for k, v in q.items():
            rows = v["rows"]
            first, last = rows[0], rows[-1]
            slope = v.get("loglog_slope", v.get("slope"))
            lines.append(f"| selected inversion, {k}: N = {first['N']} to {last['N']} | "
                         f"{1e3 * first['selected_inverse']['median_s']:.1f} ms to "
                         f"{1e3 * last['selected_inverse']['median_s']:.0f} ms, log-log slope "
                         f"{slope if isinstance(slope, str) else f'{slope:.2f}'} | - |")
    scaling = _load("scaling")
    if scaling:
        sc = scaling["results"]
        rows, ex = sc["rows"], sc["exponent"]
        lines.append(f"| coupled oscillators n = {rows[0]['n']} to {rows[-1]['n']} from a near-cycle start: iterations "
                     "of the default (auto) / none / period, exact Hessian | "
                     + "; ".join(f"n={r['n']}: {r['exact']['auto']['iterations']}/{r['exact']['none']['iterations']}/"
                                 f"{r['exact']['period']['iterations']}" for r in rows) + " | - |")
        lines.append(f"| per-iteration time n = {rows[0]['n']} to {rows[-1]['n']} ({scaling['date'][:10]}, "
                     f"{scaling['machine']['cpu']}): exact Hessian, Gauss-Newton | "
                     f"{1e3 * rows[0]['exact']['per_iteration_s']:.1f} to {1e3 * rows[-1]['exact']['per_iteration_s']:.1f} ms "
                     f"(log-log slope {ex['exact']['per_iteration_s']['all_n']:.2f}), "
                     f"{1e3 * rows[0]['gauss-newton']['per_iteration_s']:.1f} to "
                     f"{1e3 * rows[-1]['gauss-newton']['per_iteration_s']:.1f} ms "
                     f"(slope {ex['gauss-newton']['per_iteration_s']['all_n']:.2f}) | linear in n (Gauss-Newton), "
                     "quadratic (exact) |")
    if solve:
        nf = solve["results"]["noise_floor"]
        lines.append("")
        lines.append("| noise floor eps | status | cost l | relative gap to exact mode | max abs x1, x2 |")
        lines.append("|---|---|---|---|---|")
        for row in nf["rows"]:
            lines.append(f"| {row['eps']:.0e} | {row['status']} | {row['cost']:.9f} | {row['relative_cost_gap']:.1e} | "
                         f"{row['amplitude'][0]:.6f}, {row['amplitude'][1]:.6f} |")
        lines.append(f"| exact | converged | {nf['exact_cost']:.9f} | 0 | "
                     f"{nf['exact_amplitude'][0]:.6f}, {nf['exact_amplitude'][1]:.6f} |")
    text = "\n".join(lines) + "\n"
    (RESULTS_DIR / "summary.md").write_text(text)
    return text


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--summary-only", action="store_true")
    args = ap.parse_args()
    if not args.summary_only:
        from benchmarks import bench_lmdp, bench_policy, bench_posterior, bench_robustness, bench_scaling, bench_solve
        bench_solve.main()
        bench_scaling.main()
        bench_policy.main()
        bench_lmdp.main()
        bench_posterior.main([])
        bench_robustness.main()  # quoted on the docs' results page beside its figure, not in summary.md
    print(summary())


if __name__ == "__main__":
    main()
