"""Fault sweep of quadteam's CLIs (train, evaluate, sweep, compare, export).

Run from the repository root, as root (it mounts two small tmpfs):

    nice -n 19 .venv/bin/python bench/fault_sweep.py --out /tmp/fsweep/out

It trains one tiny run (--base, made if missing), copies it for every case
that damages something, runs each case as a subprocess under a hang guard
(--timeout) and classifies the outcome:

  clear_error        non-zero exit, no "Traceback" in stderr
  traceback          a Python traceback was printed
  silent_acceptance  exit 0 for an input that should have been refused
  data_lost          a file that existed before (policy.npz, metrics.jsonl,
                     config.json, checkpoints) is gone or changed (sha256)
                     although the case should have left it alone
  ok                 a valid case that should succeed did
  hang               the hang guard fired

It writes OUT/cases.jsonl (name, argv, expected, outcome, rc, stderr tail)
and OUT/summary.json (counts per outcome). Cases past --budget seconds are
recorded as "not_run". Scratch directories go under /tmp/fsweep/.
"""
import argparse, hashlib, json, os, shutil, signal, subprocess, sys, time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = str(ROOT / ".venv/bin/python")
S = Path("/tmp/fsweep")
BASE = S / "base"
TINY = ["--config", "cpu", "--scenario", "straight", "--backend", "mujoco", "--num_envs", "4",
        "--unroll_length", "5", "--num_minibatches", "2", "--num_epochs", "1", "--hidden", "32,32",
        "--no-progress", "--final-eval", "0", "--std_anneal_to", "0", "--num_iterations", "3",
        "--checkpoint_every", "1"]
# --resume refuses --config/--scenario/--hidden (config.json fixes them)
TINY_R = [a for i, a in enumerate(TINY) if not {a, TINY[i - 1]} & {"--config", "--scenario", "--hidden"}]
EV = ["--episodes", "2", "--backend", "mujoco"]   # evaluate adds --no-video
PROTECT = ["policy.npz", "metrics.jsonl", "config.json", "checkpoints"]
CASES = []


def case(name, cli, args, expected, setup=None, protect=(), sigint=None, refused_only=False):
    """expected: 'error' (should be refused), 'ok' (should succeed) or
    'either' (a clear refusal or a success both acceptable).  refused_only:
    ``protect`` holds only when the case is refused (a resume that succeeds
    to more iterations rewrites config.json's num_iterations, as it says)."""
    CASES.append(dict(name=name, cli=cli, args=args, expected=expected, setup=setup,
                      protect=list(protect), sigint=sigint, refused_only=refused_only))


def sh(*cmd):
    subprocess.run(list(cmd), check=True, capture_output=True)


def digest(path):
    p = Path(path)
    if not p.exists():
        return None
    if p.is_file():
        return hashlib.sha256(p.read_bytes()).hexdigest()
    h = hashlib.sha256()
    for f in sorted(p.rglob("*")):
        if f.is_file():
            h.update(str(f.relative_to(p)).encode() + hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()


def copy(name, damage=None):
    """A fresh copy of the base run at /tmp/fsweep/cases/NAME, then damage(dir)."""
    d = S / "cases" / name
    shutil.rmtree(d, ignore_errors=True)
    shutil.copytree(BASE, d)
    (d / ".lock").unlink(missing_ok=True)
    if damage:
        damage(d)
    return d


# --- damage helpers ----------------------------------------------------
def put(rel, data):
    def f(d):
        p = d / rel
        if p.is_dir():
            shutil.rmtree(p)
        p.write_bytes(data) if isinstance(data, bytes) else p.write_text(data)
    return f


def rm(rel):
    def f(d):
        p = d / rel
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    return f


def truncate(rel, n=None):
    def f(d):
        b = (d / rel).read_bytes()
        (d / rel).write_bytes(b[: (len(b) // 2 if n is None else n)])
    return f


def as_dir(rel):
    def f(d):
        (d / rel).unlink()
        (d / rel).mkdir()
    return f


def wrong_keys(d):
    import zipfile
    with zipfile.ZipFile(BASE / "policy.npz") as src, zipfile.ZipFile(d / "policy.npz", "w") as z:
        for n in src.namelist():
            z.writestr("renamed_" + n, src.read(n))


POLICY_DAMAGE = {"truncated": truncate("policy.npz"), "random": put("policy.npz", os.urandom(4096)),
                 "empty": put("policy.npz", b""), "wrongkeys": wrong_keys, "isdir": as_dir("policy.npz")}
CONFIG_DAMAGE = {"missing": rm("config.json"), "empty": put("config.json", ""),
                 "badjson": put("config.json", "{not json"), "wrongfields": put("config.json", '{"a": 1}'),
                 "truncated": truncate("config.json")}


def build():
    R = lambda n, dmg=None: (lambda: [str(copy(n, dmg))])   # setup returns extra positional args
    # damaged policy / config for each consumer
    for kind, dmg in POLICY_DAMAGE.items():
        for cli, extra in [("evaluate", EV + ["--no-video"]), ("sweep", EV + ["--masses", "8"]),
                           ("export", []), ("compare", EV + ["--out", f"{S}/cases/cmp_pol_{kind}"])]:
            n = f"{cli}_policy_{kind}"
            case(n, cli, extra, "error", R(n, dmg), ["config.json", "metrics.jsonl", "checkpoints"])
        n = f"train_initfrom_policy_{kind}"
        case(n, "train", TINY + ["--run-dir", f"{S}/cases/{n}_new"], "error",
             (lambda n=n, dmg=dmg: ["--init-from", str(copy(n, dmg) / "policy.npz")]), [])
    for kind, dmg in CONFIG_DAMAGE.items():
        for cli, extra in [("evaluate", EV + ["--no-video"]), ("sweep", EV + ["--masses", "8"]),
                           ("export", []), ("compare", EV + ["--out", f"{S}/cases/cmp_cfg_{kind}"])]:
            n = f"{cli}_config_{kind}"
            case(n, cli, extra, "error", R(n, dmg), ["policy.npz", "metrics.jsonl", "checkpoints"])
        n = f"resume_config_{kind}"
        case(n, "train", TINY_R, "error", (lambda n=n, dmg=dmg: ["--resume", str(copy(n, dmg))]),
             ["policy.npz", "metrics.jsonl", "checkpoints"])
    # damaged metrics / checkpoints given to --resume
    for kind, dmg in {"metrics_missing": rm("metrics.jsonl"), "metrics_badline": put("metrics.jsonl", "{oops\n"),
                      "ckpt_missing": rm("checkpoints"), "ckpt_empty": put("checkpoints/3/default/_METADATA", b""),
                      "ckpt_random": put("checkpoints/3/default/manifest.ocdbt", os.urandom(512)),
                      "ckpt_isfile": put("checkpoints", b"x")}.items():
        # train on one more iteration; falling back to an older intact checkpoint or
        # rebuilding metrics is as acceptable as a clear refusal
        n = f"resume_{kind}"
        case(n, "train", TINY_R[:-4] + ["--num_iterations", "4"], "error" if kind == "ckpt_missing" else "either",
             (lambda n=n, dmg=dmg: ["--resume", str(copy(n, dmg))]), ["config.json"], refused_only=True)
    # evaluate/export on a run whose checkpoints or metrics are gone: policy.npz suffices
    for cli, extra in [("evaluate", EV + ["--no-video"]), ("export", [])]:
        n = f"{cli}_no_checkpoints_metrics"
        case(n, cli, extra, "ok", R(n, lambda d: (rm("checkpoints")(d), rm("metrics.jsonl")(d))),
             ["policy.npz", "config.json"])
    # resume edge cases
    case("resume_finished", "train", TINY_R, "either", lambda: ["--resume", str(copy("resume_finished"))],
         ["policy.npz", "config.json", "checkpoints"])
    case("resume_empty_dir", "train", TINY_R, "error", lambda: (mk(S / "cases/empty"), ["--resume", f"{S}/cases/empty"])[1])
    case("resume_only_checkpoints", "train", TINY_R, "error", lambda: ["--resume", str(copy(
         "resume_only_ckpt", lambda d: [rm(f)(d) for f in ("config.json", "metrics.jsonl", "policy.npz", "tb")]))])
    case("resume_changed_num_envs", "train", TINY_R[:2] + ["--num_envs", "8"] + TINY_R[4:-4] + ["--num_iterations", "4"],
         "either", lambda: ["--resume", str(copy("resume_numenvs"))], ["policy.npz"])
    case("resume_missing_dir", "train", TINY_R + ["--resume", f"{S}/cases/nope"], "error")
    # absurd training values (each on a fresh run dir)
    for i, extra in enumerate([["--num_envs", "0"], ["--num_envs", "-1"], ["--num_envs", "1e9"],
                               ["--learning_rate", "nan"], ["--learning_rate", "-1"],
                               ["--env", "forward_speed=100,100"], ["--env", "payload_mass=-3"],
                               ["--env", "payload_mass"], ["--env", "no_such_key=1"], ["--time-limit", "-1"],
                               ["--hidden", "0,abc"], ["--hidden", "0"], ["--init-std", "nan"], ["--init-std", "-1"],
                               ["--init-from", f"{S}/cases/missing_policy"], ["--num_iterations", "-5"],
                               ["--discount", "2"], ["--scenario", "moon"], ["--backend", "gpu"],
                               ["--checkpoint_every", "0"], ["--num_minibatches", "3"], ["--env", "=1"]]):
        case("train_" + "_".join(extra).strip("-").replace("/", "_")[:40] + f"_{i}", "train",
             TINY + extra + ["--run-dir", f"{S}/cases/absurd{i}"], "error")
    for n, text in {"unknown_key": 'no_such_key = 3\n', "wrong_type": 'num_envs = "many"\n',
                    "bad_toml": 'num_envs = = 3\n', "unknown_section": '[bogus]\nx = 1\n'}.items():
        p = S / f"cfg_{n}.toml"
        case(f"train_toml_{n}", "train", TINY[2:] + ["--run-dir", f"{S}/cases/toml_{n}"], "error",
             (lambda p=p, text=text: (p.write_text(text), ["--config", str(p)])[1]))
    case("train_config_nonexistent", "train", ["--config", f"{S}/nope.toml"] + TINY[2:], "error")
    # run dir for a new training already holds a finished run: must not be clobbered
    case("train_rundir_existing_run", "train", TINY, "either",
         lambda: ["--run-dir", str(copy("train_existing"))], PROTECT)
    # absurd evaluation values
    for i, extra in enumerate([["--speed", "50"], ["--episodes", "0"], ["--episodes", "-1"], ["--payload-mass", "-3"],
                               ["--payload-mass", "nan"], ["--joint-noise", "-1"], ["--yaw-rate", "100"],
                               ["--level", "-4"], ["--scenario", "moon"], ["--push-every", "0"],
                               ["--obs-noise", "-1"], ["--speed", "abc"]]):
        case(f"evaluate_{extra[0][2:]}_{extra[1]}_{i}", "evaluate", EV + ["--no-video"] + extra
             + ["--out", f"{S}/cases/ev{i}"], "error", lambda: [str(BASE)], PROTECT)
    for i, extra in enumerate([["--masses", "-1"], ["--masses", "abc"], ["--episodes", "0"], ["--speeds", "50"],
                               ["--masses"], ["--yaw-rates", "nan"]]):
        case(f"sweep_{'_'.join(extra)[2:]}_{i}", "sweep", EV + ["--masses", "8"] + extra +
             ["--out", f"{S}/cases/sw{i}"], "error", lambda: [str(BASE)], PROTECT)
    for i, extra in enumerate([["--episodes", "0"], ["--speed", "50"], ["--payload-mass", "-3"]]):
        case(f"compare_{extra[0][2:]}_{extra[1]}_{i}", "compare", EV + extra + ["--out", f"{S}/cases/cmp{i}"],
             "error", lambda: [str(BASE)], PROTECT)
    case("compare_no_out", "compare", EV, "error", lambda: [str(BASE)], PROTECT)
    case("compare_missing_run", "compare", EV + ["--out", f"{S}/cases/cmpm"], "error", lambda: [f"{S}/nope"])
    case("export_missing_run", "export", [f"{S}/nope"], "error")
    case("evaluate_missing_run", "evaluate", EV + ["--no-video", f"{S}/nope"], "error")
    case("evaluate_run_is_file", "evaluate", EV + ["--no-video"], "error",
         lambda: (Path(S / "afile").write_text("x"), [str(S / "afile")])[1])
    # names of written files
    for i, nm in enumerate(["a/b", "../../escape", "", "..", ".", "/abs/x"]):
        case(f"sweep_name_{i}_{nm.replace('/', '_') or 'empty'}", "sweep", EV + ["--masses", "8", "--name", nm],
             "error", R(f"sweep_name{i}"), PROTECT)
    case("sweep_name_dots_ok", "sweep", EV + ["--masses", "8", "--name", "v1.2"], "ok", R("sweep_dots"), PROTECT)
    afile = lambda: Path(S / "afile").write_text("x")
    case("evaluate_out_is_file", "evaluate", EV + ["--no-video", "--out", str(S / "afile")], "error",
         lambda: (afile(), [str(BASE)])[1], PROTECT)
    case("sweep_out_is_file", "sweep", EV + ["--masses", "8", "--out", str(S / "afile")], "error",
         lambda: (afile(), [str(BASE)])[1], PROTECT)
    case("export_out_is_file", "export", ["--out", str(S / "afile")], "error", lambda: (afile(), [str(BASE)])[1], PROTECT)
    case("compare_out_under_file", "compare", EV + ["--out", str(S / "afile/x")], "error",
         lambda: (afile(), [str(BASE)])[1], PROTECT)
    # --out is a file stem: DIR/x writes DIR/x.csv etc. beside DIR, which is as documented
    case("compare_out_stem_of_dir", "compare", EV + ["--out", f"{S}/cases/stemdir"], "ok",
         lambda: (mk(S / "cases/stemdir"), [str(BASE)])[1], PROTECT)
    # full disk: a 2 MiB tmpfs filled to the brim
    full = S / "full"
    for cli, extra in [("train", TINY + ["--run-dir", f"{full}/run"]), ("evaluate", EV + ["--no-video", "--out", f"{full}/ev"]),
                       ("sweep", EV + ["--masses", "8", "--out", f"{full}/sw"]), ("export", ["--out", f"{full}/onnx"]),
                       ("compare", EV + ["--out", f"{full}/cmp"])]:
        case(f"full_disk_{cli}", cli, extra, "error", (lambda cli=cli: [] if cli == "train" else [str(BASE)]), PROTECT)
    case("full_disk_resume", "train", TINY_R, "error", lambda: ["--resume", f"{full}/base"], [])
    # read-only: a tmpfs holding a copy of the base run, remounted ro
    ro = S / "ro"
    for cli, extra in [("evaluate", EV + ["--no-video"]), ("sweep", EV + ["--masses", "8"]), ("export", []),
                       ("train", TINY_R + ["--resume"])]:
        case(f"readonly_{cli}", cli, extra, "error", lambda: [f"{ro}/base"])
    case("readonly_train_new", "train", TINY + ["--run-dir", f"{ro}/new"], "error")
    case("readonly_compare_out", "compare", EV + ["--out", f"{ro}/cmp"], "error", lambda: [str(BASE)], PROTECT)
    # double SIGINT to a tiny training after its first iteration is logged
    case("train_double_sigint", "train", TINY[:-4] + ["--num_iterations", "200", "--checkpoint_every", "1",
         "--run-dir", f"{S}/cases/sigint"], "either", sigint=True)
    # valid baselines
    case("evaluate_ok", "evaluate", EV + ["--no-video", "--out", f"{S}/cases/ev_ok"], "ok", lambda: [str(BASE)], PROTECT)
    case("export_ok", "export", ["--out", f"{S}/cases/onnx_ok"], "ok", lambda: [str(BASE)], PROTECT)


def mk(p):
    shutil.rmtree(p, ignore_errors=True)
    Path(p).mkdir(parents=True)


def mounts():
    for m, size in ((S / "full", "2m"), (S / "ro", "64m")):   # ro must hold a whole run
        mk(m)
        sh("mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(m))
    subprocess.run(["cp", "-r", str(BASE), str(S / "full/base")], capture_output=True)  # may not fit
    subprocess.run(["dd", "if=/dev/zero", f"of={S}/full/filler", "bs=64k"], capture_output=True)
    sh("cp", "-r", str(BASE), str(S / "ro/base"))
    sh("mount", "-o", "remount,ro", str(S / "ro"))


def unmount():
    for m in (S / "ro", S / "full"):
        subprocess.run(["umount", str(m)], capture_output=True)


def run_case(c, timeout):
    pos = c["setup"]() if c["setup"] else []
    argv = [PY, "-m", f"train.{c['cli']}"] + pos + c["args"]
    rundir = next((Path(a) for a in pos if a.startswith(str(S))), None)
    if c["cli"] == "train" and "--init-from" in pos:
        rundir = None
    before = {f: digest(rundir / f) for f in c["protect"]} if rundir else {}
    before = {f: h for f, h in before.items() if h is not None}
    p = subprocess.Popen(["nice", "-n", "19"] + argv, cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    if c["sigint"]:
        metrics = S / "cases/sigint/metrics.jsonl"
        t0 = time.time()
        while p.poll() is None and time.time() - t0 < timeout and not (
                metrics.exists() and metrics.read_text().count("\n") >= 1):
            time.sleep(0.5)
        p.send_signal(signal.SIGINT); time.sleep(1.0); p.send_signal(signal.SIGINT)
    try:
        out, err = p.communicate(timeout=timeout)
        rc = p.returncode
    except subprocess.TimeoutExpired:
        p.kill(); out, err = p.communicate(); rc = None
    text = (out or "") + (err or "")
    lost = [f for f, h in before.items() if digest(rundir / f) != h]
    if c["refused_only"] and rc == 0:
        lost = []
    if c["sigint"] and rc is not None:   # the interrupted run must stay resumable
        d = S / "cases/sigint"
        try:
            [json.loads(l) for l in (d / "metrics.jsonl").read_text().splitlines() if l.strip()]
            if not (d / "config.json").exists() or not list((d / "checkpoints").iterdir()):
                lost.append("config.json/checkpoints")
        except (OSError, ValueError):
            lost.append("metrics.jsonl")
    if rc is None:
        outcome = "hang"
    elif "Traceback" in text:
        outcome = "traceback"
    elif lost:
        outcome = "data_lost"
    elif rc != 0:
        outcome = "clear_error"
    else:
        outcome = "silent_acceptance" if c["expected"] == "error" else "ok"
    return dict(name=c["name"], argv=argv[1:], expected=c["expected"], outcome=outcome, rc=rc,
                changed=lost, stderr_tail=(err or out or "")[-300:])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--timeout", type=float, default=600, help="hang guard per case (s)")
    ap.add_argument("--budget", type=float, default=1e9, help="start no case after this many seconds")
    ap.add_argument("--only", default="", help="run only cases whose name contains this")
    ap.add_argument("--keep", action="store_true", help="keep OUT/cases.jsonl, skip the cases it holds")
    a = ap.parse_args()
    if not (BASE / "policy.npz").exists():
        sh("nice", "-n", "19", PY, "-m", "train.train", *TINY, "--run-dir", str(BASE))
    build()
    a.out.mkdir(parents=True, exist_ok=True)
    done = {}
    if a.keep and (a.out / "cases.jsonl").exists():
        done = {r["name"]: r for r in map(json.loads, (a.out / "cases.jsonl").read_text().splitlines())
                if r["outcome"] != "not_run"}   # those run now
        (a.out / "cases.jsonl").write_text("".join(json.dumps(r) + "\n" for r in done.values()))
    matrix = ("_policy_", "_config_")   # the big damage matrix runs last: one-off cases first
    cases = sorted((c for c in CASES if a.only in c["name"]), key=lambda c: any(m in c["name"] for m in matrix))
    t0, counts = time.time(), {}
    for r in done.values():
        counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
    try:
        mounts()
        with open(a.out / "cases.jsonl", "a" if a.keep else "w") as f:
            for i, c in enumerate(cases):
                if c["name"] in done:
                    continue
                if time.time() - t0 > a.budget:
                    r = dict(name=c["name"], argv=c["args"], expected=c["expected"], outcome="not_run",
                             rc=None, stderr_tail="")
                else:
                    r = run_case(c, a.timeout)
                counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
                f.write(json.dumps(r) + "\n"); f.flush()
                print(f"[{i + 1}/{len(cases)} {time.time() - t0:5.0f}s] {r['outcome']:17} {c['name']}", flush=True)
    finally:
        unmount()
    summary = dict(cases=len(cases), counts=counts, wall_s=round(time.time() - t0, 1))
    (a.out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary))


if __name__ == "__main__":
    sys.exit(main())
