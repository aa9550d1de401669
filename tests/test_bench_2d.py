"""``ks-torchrl bench 2d``: its rows at the smallest size (speed is reported, never asserted)."""
from ks_torchrl.analysis import bench, peers

KEYS = {"N", "batch", "dtype", "scheme", "dt", "threads", "steps_per_s", "peer", "peer_steps_per_s", "ratio"}


def test_bench_2d_rows_have_the_documented_keys():
    rows = bench.kolmogorov_rows(sizes=(16,), batches=(1, 2), n_steps=2, with_peers=False, min_time=0.02)
    assert [(r["N"], r["batch"], r["dtype"]) for r in rows] == [(16, 1, "float64"), (16, 2, "float64"),
                                                                (16, 1, "float32"), (16, 2, "float32")]
    for r in rows:
        assert set(r) == KEYS and r["scheme"] == "etdrk2" and r["dt"] == 0.01
        assert r["steps_per_s"] > 0 and r["peer"] is None and r["peer_steps_per_s"] is None and r["ratio"] is None
    text = bench.format_2d(rows)
    assert "/ exponax" in text and "rows skipped" in text
    assert bench.SUITES["2d"] == (bench.kolmogorov_suite, bench.format_2d_suite)


def test_bench_2d_env_and_apg_rows():
    from ks_torchrl.analysis.bench_2d import kolmogorov_apg_row, kolmogorov_env_rows
    env = kolmogorov_env_rows(N=16, batches=(2,), lattice=4, steps=2, min_time=0.02)
    assert env[0]["frames_per_s"] > 0 and env[0]["solver_steps_per_s"] == 10 * env[0]["frames_per_s"]
    apg = kolmogorov_apg_row(N=16, batch=2, horizon=0.2, lattice=4)
    assert apg["iteration_s"] == apg["forward_s"] + apg["backward_s"] > 0 and apg["peak_rss_gb"] > 0
    text = bench.format_2d_suite({"solver": [], "env": env, "apg": apg})
    assert "one APG iteration, N = 16, 2 starts over 0.2 time units" in text


PEER_ROWS = """
import json
from ks_torchrl.analysis import bench, peers
rows = bench.kolmogorov_rows(sizes=(16,), batches=(2,), n_steps=2, min_time=0.02)
print(json.dumps({"available": peers.available(), "rows": rows}))
"""


def test_bench_2d_peer_rows_beside_the_project_where_exponax_is_importable():
    """In a process of its own: JAX's threads must not meet a later fork of the suite's worker."""
    import json
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", PEER_ROWS], check=True, capture_output=True, text=True, timeout=120)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    for r in result["rows"]:
        assert set(r) == KEYS and r["steps_per_s"] > 0
        if result["available"]:
            assert r["peer"] == peers.PEER and r["peer_steps_per_s"] > 0
            assert r["ratio"] == r["steps_per_s"] / r["peer_steps_per_s"]
        else:
            assert r["peer"] is None and r["ratio"] is None
