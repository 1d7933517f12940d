"""``lookdev report``: exit codes, report.json, the cache, index.html in headless Chromium, XSS, Dask.

Every render here is the real renderer (lookdev.render.render) on tiny 32x32 packets; the
"good" packet's photos are renders of its own presets, so they pass, the "bad" packet's photo
is flat grey, so it fails.
"""
import json
import os
import re
import shutil
import subprocess
import textwrap
from pathlib import Path

import numpy as np
import pytest
import trimesh

from lookdev.tools.report import _resize_to, cache_key, render_settings, run_report
from lookdev.cli import main as cli_main
from lookdev.io.images import write_exr, write_png
from lookdev.io.packet import load_packet
from lookdev.io.preset import default_preset, dumps, load_preset, save_preset, with_values

CHROMIUM = "/usr/bin/chromium"
XSS_DESC = "<script>alert(1)</script>"
XSS_OBJECT = "<img src=x onerror=alert(2)>"
XSS_PRESET = "<script>alert(3)</script> & friends"
XSS_FILE = "photos/x<b>y</b>.exr"
SIZE = 32
Q = "draft"  # the tests' render quality (draft compiles and renders faster; the report code is the same)


def write_packet(root: Path, name: str, slot: str, photos, description="", object_name="ball", files=None):
    """A sphere packet: photos = [(photo_name, role, image (H,W,3))]; one distant light and a dome each."""
    (root / "geometry").mkdir(parents=True, exist_ok=True)
    (root / "photos").mkdir(exist_ok=True)
    trimesh.creation.icosphere(2, radius=10.0).export(root / "geometry/ball.ply")
    txt = (f'format = "lookdev-packet/1"\nname = "{name}"\ndescription = {json.dumps(description)}\nunits = "mm"\n'
           f'[[objects]]\nname = {json.dumps(object_name)}\nmesh = "geometry/ball.ply"\nmaterial = "{slot}"\n')
    for i, (ph, role, img) in enumerate(photos):
        f = (files or {}).get(ph, f"photos/{ph}.exr")
        write_exr(root / f, img)
        z = 60.0 if i == 0 else -60.0
        txt += textwrap.dedent(f'''
            [[photos]]
            name = "{ph}"
            file = {json.dumps(f)}
            colorspace = "lin_rec709"
            role = "{role}"
            [photos.camera]
            position = [0.0, 0.0, {z}]
            look_at = [0.0, 0.0, 0.0]
            fov_y_deg = 25.0
            [[photos.lights]]
            kind = "distant"
            direction = [-0.5, -0.6, -1.0]
            intensity = 3.0
            [[photos.lights]]
            kind = "dome"
            intensity = 0.1
            ''')
    (root / "packet.toml").write_text(txt)
    return root


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """presets/{food,veg}.toml (+ a fit.json and loss.png beside them), packets good (2 photos) and bad (1)."""
    from lookdev.tools.rendering import load_presets_for, render

    root = tmp_path_factory.mktemp("report")
    presets = root / "presets"
    presets.mkdir()
    save_preset(default_preset("food"), presets / "food.toml")
    veg = with_values(default_preset("veg"), {"diffuse.color": (0.2, 0.5, 0.1)}, description=XSS_PRESET)
    save_preset(veg, presets / "veg.toml")
    _fit_outdir(presets)
    grey = np.full((SIZE, SIZE, 3), 0.2, np.float32)
    good = write_packet(root / "packets/good", "good", "food", [("front", "fit", grey), ("back", "holdout", grey)])
    pk = load_packet(good)
    pr = load_presets_for(pk, presets, {})
    for ph in pk.photos:  # the photo is the renderer's own image: ΔE 0
        write_exr(ph.file, render(pk, ph.name, pr, quality=Q).picture())
    write_packet(root / "packets/bad", "bad", "veg", [("front", "fit", grey)], description=XSS_DESC,
                 object_name=XSS_OBJECT, files={"front": XSS_FILE})
    out = root / "base"
    code = cli_main(["report", str(root / "packets"), "--presets", str(presets), "-o", str(out), "--quality", Q])
    return {"root": root, "presets": presets, "packets": root / "packets", "out": out, "code": code,
            "report": json.loads((out / "report.json").read_text())}


def _fit_outdir(d: Path):
    """What `lookdev fit` leaves beside its presets: fit.json and loss.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [{"name": "front", "role": "fit", "delta_e2000_mean_before": 6.0, "delta_e2000_mean_after": 0.5}]
    (d / "fit.json").write_text(json.dumps({"solver": "lm", "steps": 3, "loss": {"start": 1.0, "final": 0.1},
                                            "photos": rows}))
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.semilogy([1.0, 0.3, 0.1])
    fig.savefig(d / "loss.png")
    plt.close(fig)
    for kind in ("reference", "before", "after"):
        write_png(d / f"front.{kind}.png", np.full((8, 8, 3), 0.3, np.float32))


def _metrics(report):
    keys = ("delta_e2000_mean", "delta_e2000_median", "delta_e2000_p95", "delta_e2000_max", "ssim")
    return {(p["name"], ph["name"]): [ph[k] for k in keys] for p in report["packets"] for ph in p["photos"]}


def test_report_json_schema_and_verdicts(batch):
    rep = batch["report"]
    assert batch["code"] == 1  # bad fails its threshold
    assert rep["format"] == "lookdev-report/1"
    by = {p["name"]: p for p in rep["packets"]}
    assert set(by) == {"good", "bad"} and all(p["status"] == "ok" for p in by.values())
    for p in by.values():
        for ph in p["photos"]:
            for k in ("name", "role", "delta_e2000_mean", "delta_e2000_median", "delta_e2000_p95", "ssim", "pass"):
                assert k in ph
            for kind in ("reference", "render", "delta_e"):
                assert (batch["out"] / ph["images"][kind]).is_file()
    good = {ph["name"]: ph for ph in by["good"]["photos"]}
    assert good["front"]["role"] == "fit" and good["back"]["role"] == "holdout"
    assert all(ph["pass"] and ph["delta_e2000_mean"] < 1e-3 and ph["ssim"] > 0.999 for ph in good.values())
    assert good["back"]["threshold"] == 3.0 and good["front"]["threshold"] == 2.0
    (bad,) = by["bad"]["photos"]
    assert not bad["pass"] and bad["delta_e2000_mean"] > 2.0
    assert rep["summary"]["photos"] == 3 and rep["summary"]["exit_status"] == 1
    # fit history found beside the presets; turntable rendered or skipped with a note
    for pr in rep["presets"]:
        fit = pr["fit"]
        assert fit["summary"]["loss_final"] == 0.1 and (batch["out"] / fit["loss"]).is_file()
        (ph,) = fit["photos"]
        assert ph["delta_e2000_mean_after"] == 0.5 and sorted(ph["images"]) == ["after", "before", "reference"]
        assert all((batch["out"] / rel).is_file() for rel in ph["images"].values())
        assert pr["turntable"] is None  # not asked for
        # each preset's MaterialX export is on the page, and reads back as the same preset
        from lookdev.interchange.mtlx import import_mtlx

        (back,) = import_mtlx(batch["out"] / pr["export"])
        assert dumps(back) == dumps(load_preset(pr["file"]))
        assert f'href="{pr["export"]}"' in (batch["out"] / "index.html").read_text()
    assert (batch["out"] / "index.html").is_file() and (batch["out"] / "colorbar.svg").is_file()


def test_exit_codes(batch, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(batch["out"], out)  # a copy of the REPORTDIR: its cache makes these reruns free
    assert cli_main(["report", str(batch["packets"] / "good"), "--presets", str(batch["presets"]), "-o", str(out), "--quality", Q]) == 0
    # the bad packet passes with a loose threshold
    assert cli_main(["report", str(batch["packets"]), "--presets", str(batch["presets"]), "-o", str(out),
                     "--max-delta-e", "1000", "--quality", Q]) == 0
    assert cli_main(["report", str(batch["packets"]), "--presets", str(tmp_path / "nope"), "-o", str(out)]) == 2
    assert cli_main(["report", str(tmp_path / "missing"), "--presets", str(batch["presets"]), "-o", str(out)]) == 2
    assert cli_main(["report", str(batch["packets"]), "--presets", str(batch["presets"]), "-o", str(out),
                     "--bind", "bad:veg=" + str(tmp_path / "none.toml")]) == 2
    # a broken packet is an error row, the batch goes on, status 1
    broken = tmp_path / "more" / "broken"
    shutil.copytree(batch["packets"] / "good", broken)
    (broken / "photos" / "back.exr").unlink()
    good2 = tmp_path / "more" / "good"
    shutil.copytree(batch["packets"] / "good", good2)
    code = cli_main(["report", str(tmp_path / "more"), "--presets", str(batch["presets"]), "-o", str(out), "--quality", Q])
    assert code == 1
    rep = json.loads((out / "report.json").read_text())
    rows = {Path(p["path"]).name: p for p in rep["packets"]}
    assert rows["broken"]["status"] == "error" and "back.exr" in rows["broken"]["error"]
    assert rows["good"]["status"] == "ok" and all(ph["pass"] for ph in rows["good"]["photos"])
    assert rows["good"]["cached"]  # same content as packets/good, in another folder


def test_rerun_renders_only_what_changed(batch, tmp_path):
    from lookdev.tools.rendering import render

    calls = []

    def counting(packet, photo, presets, **kw):
        calls.append((packet.name, photo))
        return render(packet, photo, presets, **kw)

    presets = tmp_path / "presets"
    shutil.copytree(batch["presets"], presets)
    out = tmp_path / "out"
    kw = dict(render_fn=counting, progress=False, quality=Q)
    first = run_report([batch["packets"]], presets, out, **kw)
    assert sorted(calls) == [("bad", "front"), ("good", "back"), ("good", "front")]
    assert _metrics(first) == _metrics(batch["report"])
    calls.clear()
    again = run_report([batch["packets"]], presets, out, **kw)
    assert calls == [] and again["summary"]["cached"] == 2 and _metrics(again) == _metrics(first)
    veg = load_preset(presets / "veg.toml")
    save_preset(with_values(veg, {"diffuse.color": (0.3, 0.5, 0.1)}), presets / "veg.toml")
    third = run_report([batch["packets"]], presets, out, **kw)
    assert calls == [("bad", "front")]
    assert _metrics(third)[("good", "front")] == _metrics(first)[("good", "front")]
    assert _metrics(third)[("bad", "front")] != _metrics(first)[("bad", "front")]


def test_cache_key_follows_content_not_paths(batch, tmp_path):
    from lookdev.tools.rendering import load_presets_for

    settings = render_settings("final", 1.0)
    src = batch["packets"] / "good"
    copy = tmp_path / "elsewhere"
    shutil.copytree(src, copy)
    k = lambda d: cache_key(load_packet(d), load_presets_for(load_packet(d), batch["presets"], {}), settings)
    assert k(src) == k(copy)
    with open(copy / "geometry" / "ball.ply", "ab") as f:  # one more byte in a referenced file
        f.write(b"\n")
    assert k(copy) != k(src)
    assert cache_key(load_packet(src), load_presets_for(load_packet(src), batch["presets"], {}),
                        render_settings("final", 0.5)) != k(src)


def test_html_escapes_packet_and_preset_strings(batch):
    page = (batch["out"] / "index.html").read_text()
    for raw in (XSS_DESC, XSS_OBJECT, "<b>y</b>", "<script>alert(3)"):
        assert raw not in page
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert "&lt;img src=x onerror=alert(2)&gt;" in page
    assert "&lt;script&gt;alert(3)&lt;/script&gt; &amp; friends" in page
    assert "x&lt;b&gt;y&lt;/b&gt;.exr" in page
    assert len(re.findall(r"<script>", page)) == 1  # only the page's own sorting script


def _chromium(args, tmp_path, name):
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: run `make test` (it installs Debian's chromium) to test the report page")
    prof = tmp_path / f"profile-{name}"
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={prof}", "--enable-logging=stderr", "--v=0", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_index_html_in_headless_chromium(batch, tmp_path):
    url = (batch["out"] / "index.html").resolve().as_uri()
    dom = _chromium(["--virtual-time-budget=3000", "--dump-dom", url], tmp_path, "dom")
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert not re.search(r"Uncaught|CONSOLE\(\d+\).*[Ee]rror", dom.stderr), dom.stderr[-2000:]
    html = dom.stdout
    rows = re.findall(r'<tr class="photo-row[^"]*"[^>]*>', html)
    assert len(rows) == 3  # one row per photo
    assert 'data-sorted="worst:desc"' in html  # the page's script ran
    worst = [float(re.search(r'data-worst="([^"]*)"', r).group(1)) for r in rows]
    assert worst == sorted(worst, reverse=True) and 'data-packet="bad"' in rows[0]
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html and "<script>alert(1)" not in html
    assert "onerror=alert(2)" not in html.replace("&lt;img src=x onerror=alert(2)&gt;", "")
    shot = tmp_path / "report-screenshot.png"
    res = _chromium([f"--screenshot={shot}", "--window-size=1280,2000", url], tmp_path, "shot")
    assert res.returncode == 0 and shot.is_file() and shot.stat().st_size > 10_000, res.stderr[-2000:]
    keep = batch["out"].parent / "report-screenshot.png"  # tests' artifact, beside the report
    shutil.copy(shot, keep)


# The hostile-name cases of tests/robustness/test_html.py (a script, an attribute-breaking payload, a
# preset description) plus hostile file and folder names. Each marks the page if it ever runs: it
# appends "|PW" + "NED:<tag>" to the title, a string that no escaped copy of the payload holds.
def _mark(tag):
    return f"document.title+='|PW'+'NED:{tag}'"


HOSTILE = {
    "packet description": f"<script>{_mark('description')}</script>",
    "object name": f'"><img src=x onerror="{_mark("object")}">',
    "preset description": f"'><svg onload=\"{_mark('preset')}\"><script>{_mark('preset2')}</script>",
    "photo file name": f"photos/x\"><img src=x onerror={_mark('file')}>.exr",
    "packet folder": f"pk\"><img src=x onerror={_mark('folder')}>",
    "presets folder": f"pre'><img src=x onerror={_mark('presets')}>",
}
MARKS = {"description", "object", "preset", "preset2", "file", "folder", "presets"}


def test_hostile_names_run_no_script_in_headless_chromium(tmp_path):
    """The report page of a packet and preset carrying every hostile name above, loaded in headless
    Chromium: the page's own script runs (the table gets sorted), none of the payloads does. A
    control page holding the same payloads unescaped shows the probe works: there every one fires."""
    root = tmp_path / "hostile"
    presets = root / HOSTILE["presets folder"]
    presets.mkdir(parents=True)
    save_preset(with_values(default_preset("food"), {}, description=HOSTILE["preset description"]),
                presets / "food.toml")
    grey = np.full((SIZE, SIZE, 3), 0.2, np.float32)
    pk = write_packet(root / "packets" / HOSTILE["packet folder"], "hostile", "food", [("front", "fit", grey)],
                      description=HOSTILE["packet description"], object_name=HOSTILE["object name"],
                      files={"front": HOSTILE["photo file name"]})
    out = tmp_path / "rep"
    code = cli_main(["report", str(pk), "--presets", str(presets), "-o", str(out), "--quality", Q])
    assert code == 1  # the grey photo fails its threshold; the page is written either way
    control = tmp_path / "control.html"  # the same payloads, unescaped, in the contexts they land in
    control.write_text("<!doctype html><html><head><title>control</title></head><body>"
                       + "".join(f"<p>{p}</p><p class=\"meta\" title=\"{p}\">x</p>" for p in HOSTILE.values())
                       + "</body></html>")
    for url, fired in ((control.as_uri(), True), ((out / "index.html").resolve().as_uri(), False)):
        dom = _chromium(["--virtual-time-budget=3000", "--dump-dom", url], tmp_path, "hostile" + str(fired))
        assert dom.returncode == 0, dom.stderr[-2000:]
        title = re.search(r"<title>(.*?)</title>", dom.stdout, re.S).group(1)
        if fired:  # the probe: in a page that does not escape, every payload runs and marks the title
            assert set(re.findall(r"\|PWNED:(\w+)", title)) == MARKS, title
        else:
            assert "PWNED" not in dom.stdout, (title, re.findall(r".{80}PWNED.{80}", dom.stdout))
            assert 'data-sorted="worst:desc"' in dom.stdout  # scripts do run on this page: only its own
            assert "<img src=\"x\"" not in dom.stdout and "<svg" not in dom.stdout
    # and statically: every name reached the page, as text
    page = (out / "index.html").read_text()
    import html

    for where, payload in HOSTILE.items():
        text = payload.rsplit("/", 1)[-1] if where == "photo file name" else payload
        assert html.escape(text, quote=True) in page, where


@pytest.fixture(scope="module")
def worker_env():
    """Spawned workers (Dask, process pool) use the run's fresh compile cache (tests/conftest.py,
    inherited through JAX_COMPILATION_CACHE_DIR): they load the programs ``batch``'s single-process
    report compiled, and store every program of their own (min compile time 0) for the next."""
    assert os.environ["JAX_COMPILATION_CACHE_DIR"] == os.environ["LOOKDEV_TEST_RUN_CACHE"]
    mp = pytest.MonkeyPatch()
    mp.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    yield
    mp.undo()


def test_dask_cluster_matches_single_process(batch, tmp_path, worker_env):
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        rep = run_report([batch["packets"]], batch["presets"], tmp_path / "dask",
                            scheduler=cluster.scheduler_address, progress=False, quality=Q)
    assert rep["summary"]["rendered"] == 2 and rep["summary"]["exit_status"] == 1
    base, got = _metrics(batch["report"]), _metrics(rep)
    assert base.keys() == got.keys()
    for k in base:
        assert np.allclose(got[k], base[k], atol=1e-6, rtol=1e-6), (k, np.subtract(got[k], base[k]))
    for p in rep["packets"]:  # the client wrote every image into the one REPORTDIR
        for ph in p["photos"]:
            assert all((tmp_path / "dask" / rel).is_file() for rel in ph["images"].values())


def test_process_pool_matches_single_process(batch, tmp_path, worker_env):
    rep = run_report([batch["packets"]], batch["presets"], tmp_path / "pool", workers=2, progress=False, quality=Q)
    assert rep["summary"]["rendered"] == 2
    base, got = _metrics(batch["report"]), _metrics(rep)
    for k in base:
        assert np.allclose(got[k], base[k], atol=1e-6, rtol=1e-6), (k, np.subtract(got[k], base[k]))


def test_resolution_scale_resamples_photo_and_mask():
    photo = np.zeros((8, 8, 3), np.float32)
    photo[:, 4:] = 1.0
    mask = np.zeros((8, 8), bool)
    mask[:4] = True
    ph, mk = _resize_to(photo, mask, (4, 4))
    assert ph.shape == (4, 4, 3) and mk.shape == (4, 4)
    assert np.allclose(ph[:, :2], 0.0, atol=1e-6) and np.allclose(ph[:, 2:], 1.0, atol=1e-6)
    assert mk[:2].all() and not mk[2:].any()


def test_photos_side_by_side_match_one_at_a_time(batch):
    """evaluate_packet's threads render two photos at once: same rows, same order, same numbers
    (the 'back' photo sees the ball from behind, so the two rows differ from each other)."""
    from lookdev.tools.report import Job, evaluate_packet

    job = Job(str(batch["packets"] / "good"), str(batch["presets"]), {}, Q, 1.0)
    one = evaluate_packet(job, threads=1)
    two = evaluate_packet(job, threads=2)
    assert [p["name"] for p in two["photos"]] == [p["name"] for p in one["photos"]] == ["front", "back"]
    for a, b in zip(one["photos"], two["photos"]):
        assert b["status"] == a["status"] == "ok"
        assert b["png"] == a["png"]
        assert {k: v for k, v in b.items() if k not in ("seconds", "png")} == \
            {k: v for k, v in a.items() if k not in ("seconds", "png")}
