import json, glob, math
rows = []
for f in sorted(glob.glob("stats_N*_B*_T[2-6]*.json")):
    r = json.load(open(f))
    rows.append(r)
print("| N | runs x window | E/E_lam | D/D_lam | I/I_lam | Z(k_cut)/Z_peak (k_cut, peak shell) | wall |")
print("|---|---|---|---|---|---|---|")
for r in sorted(rows, key=lambda r: r["N"]):
    f = lambda k: f'{r[k]["mean"]:.4f} ± {r[k]["stderr"]:.4f}'
    print(f'| {r["N"]} | {r["B"]} x t={r["t_spin"]:.0f}-{r["t_end"]:.0f} | {f("E")} | {f("D")} | {f("I")} | {r["spectrum_cut_over_peak"]:.2e} ({r["cut_shell"]}, {r["spectrum_peak_shell"]}) | {r["wall_s"]:.0f} s |')
by = {r["N"]: r for r in rows}
for a, b in ((32, 64), (64, 128)):
    if a in by and b in by:
        for k in ("E", "D", "I"):
            x, y = by[a][k], by[b][k]
            d = (x["mean"] - y["mean"]) / y["mean"]
            se = math.hypot(x["stderr"], y["stderr"]) / y["mean"]
            print(f"{k}: N={a} vs N={b}: rel diff {100*d:+.2f}% (combined stderr {100*se:.2f}%)")
for r in sorted(rows, key=lambda r: r["N"]):
    print(r["N"], "per-run D:", " ".join(f"{x:.4f}" for x in r["D"]["per_run"]), " E:", " ".join(f"{x:.4f}" for x in r["E"]["per_run"]))
    print(r["N"], "E/E_L at t=100 per run:", " ".join(f"{x:.3f}" for x in r["E_at_spin_end_per_run"]), "E range", r["E"]["min"], r["E"]["max"], "D range", r["D"]["min"], r["D"]["max"])
    print(r["N"], "spectrum/peak:", " ".join(f"{x/max(r['spectrum_mean']):.2e}" for x in r["spectrum_mean"]))
