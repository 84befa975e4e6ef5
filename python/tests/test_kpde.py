"""The Python binding against the command line and against exact solutions.

Run from the repository root (after `pip install ./python`):  python -m pytest python/tests
"""
import json
import os
import pathlib
import signal
import subprocess
import threading

import numpy as np
import pytest

import kpde

ROOT = pathlib.Path(__file__).resolve().parents[2]
KPDE = os.environ.get("KPDE_BIN", str(ROOT / "target" / "release" / "kpde"))


def cli_json(*args, cwd):
    out = subprocess.run([KPDE, "run", *args, "--json"], cwd=cwd, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def transport(dim, t_end=0.25):
    """A bump carried with velocity (0.5, 0.25, 0.125)[:dim] inside [-1, 1]^dim."""
    names = ["x", "y", "z"][:dim]
    speeds = [0.5, 0.25, 0.125][:dim]
    f = " + ".join(f"{a}*rho_{c}" for a, c in zip(speeds, names))
    r2 = lambda shift: " + ".join(f"({c} - {a}*{shift})^2" for a, c in zip(speeds, names))
    return {
        "title": f"{dim}-D transport from a dict",
        "dim": dim,
        "pde": {
            "f": f,
            "initial": f"max(0, 1 - ({r2(0)})/0.16)^5",
            "exact": f"max(0, 1 - ({r2('t')})/0.16)^5",
        },
        "domain": {"lower": [-1.0] * dim, "upper": [1.0] * dim, "t_end": t_end},
        "kernel": {"k": 2, "order": 4},
        "discretisation": {"h": ["2^-7", "2^-5", "2^-5"][dim - 1], "eps": ["2^-4", "2^-2", "2^-2"][dim - 1]},
        "time": {"cfl": 0.5},
    }


def test_results_are_the_command_lines_bitwise(tmp_path):
    for name in ["burgers.kpde", "transport_periodic_1d.kpde"]:
        path = ROOT / "problems" / name
        r = kpde.load(str(path)).solve(threads=2)
        cli = cli_json(str(path), "--threads", "2", "--out", str(tmp_path / name), cwd=tmp_path)
        assert r.linf_error == cli["linf_error"]
        assert r.steps == cli["steps"]
        state = np.fromfile(tmp_path / name / "state.bin", dtype="<f8")
        assert np.array_equal(r.rho.ravel(), state), name
        for k, v in cli.items():
            if k == "error_estimate":
                # The same estimate from the same companions; their seconds differ.
                for f in ("value", "vouched", "observed_exponent"):
                    assert r.summary[k].get(f) == v.get(f), f
            elif k == "memory_estimate_bytes":
                # The command line writes files here, and its estimate counts the snapshot
                # buffers; the library solve writes none.
                assert 0 < r.summary[k] < v, (r.summary[k], v)
            elif k not in ("wall_seconds", "total_seconds", "guard_seconds", "fold_skipped", "files"):
                assert r.summary[k] == v, k


def test_tol_chooses_h_and_eps_and_reaches_the_tolerance():
    r = kpde.load(str(ROOT / "problems" / "transport_periodic_1d.kpde")).solve(threads=2, tol=1e-4)
    plan = r.summary["tolerance"]
    assert r.summary["h"] == plan["h"] and r.summary["eps"] == plan["eps"]
    assert len(plan["pilots"]) >= 6
    assert r.summary["linf_error_final"] <= 3e-4
    assert r.summary["error_estimate"]["value"] > 0
    with pytest.raises(kpde.InputError, match="tol"):
        kpde.load(str(ROOT / "problems" / "transport_periodic_1d.kpde")).solve(tol=-1)


def test_out_none_writes_nothing_and_out_dir_writes_the_cli_files(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = kpde.load(str(ROOT / "problems" / "burgers.kpde"))
    p.solve(t_end=0.05)
    assert list(tmp_path.iterdir()) == [], "out=None must write no files"
    p.solve(t_end=0.05, out=str(tmp_path / "here"))
    assert (tmp_path / "here" / "summary.json").is_file()
    assert (tmp_path / "here" / "state.bin").is_file()


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_dict_problems_in_1_2_3_d(dim):
    r = kpde.from_dict(transport(dim)).solve()
    assert r.rho.shape == tuple(len(a) for a in r.grid)
    assert len(r.grid) == dim
    # The reported error is max |exact - [rho]|; the arrays reproduce it at t_end.
    final = np.max(np.abs(r.exact - r.reconstruction))
    assert final == pytest.approx(r.summary["linf_error_final"], rel=1e-9)
    assert r.linf_error < [2e-3, 5e-2, 0.2][dim - 1]
    assert r.history["t"][-1] == pytest.approx(0.25)
    assert len(r.history["t"]) == r.steps


def test_keywords_override_the_file_as_the_cli_options_do():
    p = kpde.from_dict(transport(1))
    r = p.solve(h=2.0**-8, eps="2^-5", t_end=0.1, params=None)
    assert r.summary["h"] == 2.0**-8 and r.summary["eps"] == 2.0**-5
    assert r.summary["t_end"] == pytest.approx(0.1)
    d = transport(1)
    d["pde"]["f"] = "a*rho_x"
    d["pde"]["exact"] = "max(0, 1 - ((x - a*t)^2)/0.16)^5"
    d["params"] = {"a": 0.5}
    base = kpde.from_dict(d).solve()
    faster = kpde.from_dict(d).solve(params={"a": 0.25})
    assert base.linf_error != faster.linf_error
    assert kpde.from_dict(d).solve(no_fold=True, no_hoist=True).linf_error == base.linf_error


def test_initial_array_and_its_shape_check():
    p = kpde.from_dict(transport(2))
    r0 = p.solve()
    x, y = np.meshgrid(*r0.grid, indexing="ij")
    given = np.maximum(0, 1 - (x**2 + y**2) / 0.16) ** 5
    r1 = p.solve(initial=given)
    # The same coefficients as the file's initial data (evaluated by the compiled program:
    # equal to rounding), so the same run to rounding.
    assert np.allclose(r1.rho, r0.rho, rtol=0, atol=1e-13)
    with pytest.raises(kpde.InputError, match=r"initial: an array of shape \(3, 3\)"):
        p.solve(initial=np.zeros((3, 3)))
    with pytest.raises(kpde.InputError, match="not finite"):
        p.solve(initial=np.full(given.shape, np.nan))


def test_input_error_names_the_key():
    d = transport(1)
    d["pde"]["f"] = "0.5*rho_x + q"
    with pytest.raises(kpde.InputError) as e:
        kpde.from_dict(d)
    assert "pde.f" in str(e.value) and "'q'" in str(e.value)
    assert isinstance(e.value, ValueError)
    d = transport(1)
    d["domain"]["boundary"] = "wrap"
    with pytest.raises(kpde.InputError, match="domain.boundary"):
        kpde.from_dict(d)
    with pytest.raises(kpde.InputError, match="engine"):
        kpde.from_dict(transport(1)).solve(engine="gpu")
    with pytest.raises(TypeError, match="unexpected keyword"):
        kpde.from_dict(transport(1)).solve(colour="red")


def test_solve_error_carries_the_summary():
    # The drift carried out of its box with the edge guard set to stop.
    d = transport(1, t_end=4.0)
    with pytest.raises(kpde.SolveError) as e:
        kpde.from_dict(d).solve(strict=True)
    assert isinstance(e.value, RuntimeError)
    assert e.value.summary["status"] == "failed"
    assert "reached the upper end" in str(e.value)
    # A step far above the stable one blows up.
    with pytest.raises(kpde.SolveError, match="blew up|became") as e:
        kpde.from_dict(transport(1)).solve(dt=0.3, t_end=10.0)
    assert e.value.summary["last_finite_t"] > 0


def test_progress_callback_is_called_and_throttled():
    calls = []
    p = kpde.load(str(ROOT / "problems" / "burgers.kpde"))
    r = p.solve(progress=lambda t, step, err: calls.append((t, step, err)))
    assert calls, "no progress report"
    assert all(0 < t <= 0.5 and err is not None for t, _, err in calls)
    assert len(calls) < r.steps, "throttled to about ten a second"
    with pytest.raises(ZeroDivisionError):
        p.solve(t_end=5.0, progress=lambda t, s, e: 1 / 0)
    # A solve far shorter than the throttle's period still reports its first and its last
    # step (burgers_bump: about 20 ms).
    calls = []
    r = kpde.load(str(ROOT / "problems" / "burgers_bump.kpde")).solve(
        progress=lambda t, step, err: calls.append((t, step)))
    assert len(calls) >= 2, calls
    assert calls[0][1] == 1 and calls[-1][1] == r.steps, (calls, r.steps)
    assert calls[-1][0] == pytest.approx(r.summary["t_end"])


@pytest.mark.parametrize("threads", [None, 1, 2])
def test_ctrl_c_stops_and_raises_keyboard_interrupt(threads, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = kpde.load(str(ROOT / "problems" / "burgers.kpde"))
    # SIGINT to this process from another thread, as a terminal's Ctrl-C would send it.
    timer = threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    with pytest.raises(KeyboardInterrupt):
        p.solve(h="2^-14", t_end=5.0, threads=threads)  # tens of seconds uninterrupted
    timer.cancel()
    assert list(tmp_path.iterdir()) == [], "no checkpoint files when out=None"


def test_check_sweep_and_kernel():
    c = kpde.load(str(ROOT / "problems" / "transport_periodic_1d.kpde")).check()
    assert c["boundary"].startswith("periodic (N = 1024")
    assert "stable step" in c
    s = kpde.from_dict(transport(1)).sweep(h=[2.0**-7, 2.0**-8], eps=[2.0**-4])
    assert len(s["h"]) == 2 and np.all(np.isfinite(s["linf_error"]))
    k = kpde.kernel(1, 2, 4)
    # The order-4 combination of phi_{1,2} at scales 1 and 4/5 (errata §3): -16/9 phi(r) +
    # 25/9 phi(r/s)/s, i.e. weights -16/9 and 25/9 · 5/4 = 125/36 on phi(r/s).
    assert k.scales == pytest.approx([1.0, 0.8])
    assert k.weights == pytest.approx([-16 / 9, 125 / 36])
    # Unit integral on the line: 2 * int_0^1 eta(r) dr by Simpson's rule, independent of kpde.
    r = np.linspace(0, 1, 20001)
    w = np.ones_like(r)
    w[1:-1:2], w[2:-1:2] = 4, 2
    assert 2 * (r[1] - r[0]) / 3 * np.sum(w * k.eval(r)) == pytest.approx(1.0, abs=1e-10)


def test_reproducing_kernels_through_the_one_run_path(tmp_path):
    # [kernel] reproduce from a dict and through set=..., against the command line bitwise,
    # and the independent prototype's figure for periodic transport (P = 6, eps/h = 4,
    # h = 2^-7, RK4 at dt = 0.05 eps over one period: 1.7e-7).
    path = ROOT / "problems" / "transport_periodic_1d.kpde"
    p = kpde.load(str(path))
    r = p.solve(h="2^-7", eps="4*2^-7", t_end=1, dt=0.05 * 4 * 2.0**-7, set=["kernel.reproduce=6"])
    assert r.summary["kernel"]["reproduce"] == 6
    assert r.summary["kernel"]["correction"]["conditions"] == 6
    assert abs(r.linf_error / 1.7e-7 - 1) < 0.2, r.linf_error
    cli = cli_json(str(path), "--h", "2^-7", "--eps", "4*2^-7", "--t-end", "1", "--dt", repr(0.05 * 4 * 2.0**-7),
                   "--set", "kernel.reproduce=6", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert cli["linf_error"] == r.linf_error
    d = transport(2)
    d["kernel"] = {"reproduce": 5}
    d["discretisation"] = {"h": "2^-5", "eps": "3*2^-5"}
    r2 = kpde.from_dict(d).solve()
    assert r2.summary["kernel"]["reproduce"] == 5 and r2.linf_error < 1e-2
    # Too few taps: an input error naming the key and the largest P that works.
    d["discretisation"] = {"h": "2^-5", "eps": "2*2^-5"}
    with pytest.raises(kpde.InputError, match="kernel.reproduce"):
        kpde.from_dict(d).solve()
