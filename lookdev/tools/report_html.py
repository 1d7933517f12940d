"""REPORTDIR/index.html: a static page (inline CSS and JS, images as relative files).

It opens from disk with no server and no network. Every string that comes from a packet,
a preset, a file path or an error message goes through :func:`esc` (``html.escape``), and
the script only reorders existing rows (it never builds HTML from data).
"""
from __future__ import annotations

import html
import math
from pathlib import Path
from urllib.parse import quote

from ..io.atomic import atomic_write_text


def esc(x) -> str:
    return html.escape("" if x is None else str(x), quote=True)


def src(rel: str) -> str:
    """A relative image path as a safe attribute value."""
    return esc(quote(str(rel), safe="/._-"))


def _num(v, fmt="{:.3f}") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.5em;color:#222;background:#fafafa}
h1{margin:0 0 .2em}h2{margin:1.6em 0 .3em;border-bottom:1px solid #ccc}h3{margin:1em 0 .3em}
.meta{color:#666}.pass{color:#176b2c;font-weight:600}.fail{color:#b3261e;font-weight:600}
.error{color:#fff;background:#b3261e;padding:0 .4em;border-radius:3px}
table{border-collapse:collapse;margin:.5em 0}th,td{border:1px solid #ddd;padding:.25em .6em;text-align:left}
th{background:#eee;cursor:pointer;user-select:none}th[data-dir=desc]::after{content:" \\25BC"}
th[data-dir=asc]::after{content:" \\25B2"}td.n{text-align:right;font-variant-numeric:tabular-nums}
tr.bad td{background:#fdecea}.photo{display:flex;gap:.6em;align-items:flex-start;flex-wrap:wrap;margin:.4em 0 1em}
.photo figure{margin:0}.photo img{width:256px;height:auto;image-rendering:pixelated;background:#333;display:block}
.photo img.bar{width:auto;height:220px;image-rendering:auto;background:none}
figcaption{font-size:12px;color:#555}pre{white-space:pre-wrap;background:#f0f0f0;padding:.5em}
.strip img{max-width:100%;image-rendering:auto}.note{color:#8a5a00}
"""

JS = """
(function(){
  var t=document.getElementById('summary'); if(!t) return;
  var body=t.tBodies[0];
  function val(row,key,type){var v=row.getAttribute('data-'+key); if(type==='num'){var f=parseFloat(v); return isNaN(f)?-Infinity:f;} return v||'';}
  function sortBy(key,type,dir){
    var rows=Array.prototype.slice.call(body.rows);
    rows.sort(function(a,b){var x=val(a,key,type),y=val(b,key,type); var c=x<y?-1:x>y?1:0; return dir==='asc'?c:-c;});
    rows.forEach(function(r){body.appendChild(r);});
    Array.prototype.forEach.call(t.tHead.rows[0].cells,function(th){th.removeAttribute('data-dir');});
    var th=t.querySelector('th[data-key="'+key+'"]'); if(th) th.setAttribute('data-dir',dir);
    t.setAttribute('data-sorted',key+':'+dir);
  }
  Array.prototype.forEach.call(t.tHead.rows[0].cells,function(th){
    th.addEventListener('click',function(){
      var key=th.getAttribute('data-key'),type=th.getAttribute('data-type');
      var dir=th.getAttribute('data-dir')==='desc'?'asc':'desc'; sortBy(key,type,dir);});
  });
  sortBy('worst','num','desc');
})();
"""

_COLS = [("packet", "Packet", "str"), ("photo", "Photo", "str"), ("role", "Role", "str"),
         ("mean", "ΔE mean", "num"), ("median", "ΔE median", "num"), ("p95", "ΔE p95", "num"),
         ("ssim", "SSIM", "num"), ("threshold", "Max ΔE", "num"), ("worst", "Result", "num")]


def _summary_rows(report: dict) -> list[str]:
    rows = []
    for pi, pk in enumerate(report["packets"]):
        if not pk["photos"]:  # a packet that failed before any photo: one error row
            rows.append(
                f'<tr class="error-row bad" data-packet="{esc(pk["name"])}" data-photo="" data-role="" '
                f'data-worst="1e9"><td><a href="#p{pi}">{esc(pk["name"])}</a></td><td>—</td><td>—</td>'
                f'<td colspan="5">{esc(pk.get("error"))}</td><td><span class="error">error</span></td></tr>')
        for hi, ph in enumerate(pk["photos"]):
            ok = ph.get("status") == "ok"
            mean = ph.get("delta_e2000_mean")
            # errors sort above every failure; failures above passes
            worst = 1e9 if not ok else (mean if mean is not None else 1e9)
            if ok:
                result = '<span class="pass">pass</span>' if ph.get("pass") else '<span class="fail">FAIL</span>'
            else:
                result = '<span class="error">error</span>'
            attrs = {"packet": pk["name"], "photo": ph["name"], "role": ph.get("role"),
                     "mean": mean, "median": ph.get("delta_e2000_median"), "p95": ph.get("delta_e2000_p95"),
                     "ssim": ph.get("ssim"), "threshold": ph.get("threshold"), "worst": worst}
            a = " ".join(f'data-{k}="{esc("" if v is None else v)}"' for k, v in attrs.items())
            cls = "photo-row" + ("" if ph.get("pass") else " bad")
            cells = (f'<td><a href="#p{pi}">{esc(pk["name"])}</a></td><td><a href="#p{pi}-{hi}">{esc(ph["name"])}</a></td>'
                     f'<td>{esc(ph.get("role"))}</td>')
            if ok:
                cells += "".join(f'<td class="n">{_num(ph.get(k))}</td>' for k in
                                 ("delta_e2000_mean", "delta_e2000_median", "delta_e2000_p95", "ssim"))
                cells += f'<td class="n">{_num(ph.get("threshold"), "{:g}")}</td>'
            else:
                cells += f'<td colspan="5">{esc(ph.get("error"))}</td>'
            rows.append(f'<tr class="{cls}" {a}>{cells}<td>{result}</td></tr>')
    return rows


def _packet_section(pi: int, pk: dict, colorbar: str) -> str:
    out = [f'<section class="packet" id="p{pi}"><h2>{esc(pk["name"])}'
           + (' <span class="error">error</span>' if pk["status"] == "error" else "") + "</h2>"]
    if pk.get("description"):
        out.append(f'<p class="description">{esc(pk["description"])}</p>')
    cached = " (from cache)" if pk.get("cached") else ""
    secs = pk.get("seconds")
    out.append(f'<p class="meta">{esc(pk.get("path"))}{esc(cached)}'
               + (f" — {secs:.2f} s" if isinstance(secs, (int, float)) else "") + "</p>")
    if pk.get("error"):
        out.append(f'<pre class="error-text">{esc(pk["error"])}</pre>')
    for w in pk.get("warnings") or []:
        out.append(f'<p class="note">warning: {esc(w)}</p>')
    if pk.get("objects"):
        out.append("<table><tr><th>Object</th><th>Slot</th><th>Mesh</th><th>Preset</th></tr>")
        for o in pk["objects"]:
            pr = (pk.get("presets") or {}).get(o["slot"]) or {}
            label = esc(pr.get("name", "")) + (f' <span class="meta">{esc(pr.get("file"))}</span>' if pr.get("file") else "")
            out.append(f'<tr><td>{esc(o["name"])}</td><td>{esc(o["slot"])}</td><td>{esc(o["mesh"])}</td><td>{label}</td></tr>')
        out.append("</table>")
    for hi, ph in enumerate(pk["photos"]):
        out.append(f'<h3 id="p{pi}-{hi}">{esc(ph["name"])} <span class="meta">({esc(ph.get("role"))}, '
                   f'{esc(ph.get("file"))})</span></h3>')
        if ph.get("status") != "ok":
            out.append(f'<pre class="error-text">{esc(ph.get("error"))}</pre>')
            continue
        verdict = '<span class="pass">pass</span>' if ph.get("pass") else '<span class="fail">FAIL</span>'
        out.append(f'<p>{verdict} ΔE2000 mean {_num(ph.get("delta_e2000_mean"))}, median '
                   f'{_num(ph.get("delta_e2000_median"))}, p95 {_num(ph.get("delta_e2000_p95"))}, max '
                   f'{_num(ph.get("delta_e2000_max"))}; SSIM {_num(ph.get("ssim"), "{:.4f}")}; '
                   f'{esc(ph.get("mask_pixels"))} mask pixels; threshold {_num(ph.get("threshold"), "{:g}")}</p>')
        imgs = ph.get("images") or {}
        out.append('<div class="photo">')
        for kind, cap in (("reference", "reference (photo)"), ("render", "render"), ("delta_e", "CIEDE2000 heat map")):
            if kind in imgs:
                out.append(f'<figure><img src="{src(imgs[kind])}" alt="{esc(cap)}"><figcaption>{esc(cap)}</figcaption></figure>')
        out.append(f'<figure><img class="bar" src="{src(colorbar)}" alt="colour bar"></figure></div>')
    out.append("</section>")
    return "\n".join(out)


def _preset_section(k: int, pr: dict) -> str:
    out = [f'<section class="preset" id="preset{k}"><h3>{esc(pr["name"])}</h3>']
    if pr.get("description"):
        out.append(f'<p class="description">{esc(pr["description"])}</p>')
    out.append(f'<p class="meta">{esc(pr.get("file"))}</p>')
    if pr.get("export"):
        out.append(f'<p><a href="{src(pr["export"])}">MaterialX document</a> (lookdev node + OpenPBR Surface)</p>')
    fit = pr.get("fit")
    if fit:
        out.append(f'<p>Fit history from <span class="meta">{esc(fit.get("fit_json"))}</span></p>')
        if fit.get("summary"):
            out.append("<table>" + "".join(f"<tr><td>{esc(a)}</td><td>{esc(b)}</td></tr>"
                                           for a, b in fit["summary"].items()) + "</table>")
        if fit.get("loss"):
            out.append(f'<figure><img src="{src(fit["loss"])}" alt="loss curve" style="width:420px">'
                       '<figcaption>loss per step</figcaption></figure>')
        for ph in fit.get("photos", []):
            imgs = ph.get("images") or {}
            out.append(f'<h4>{esc(ph["name"])} <span class="meta">{esc(ph.get("role") or "")} — ΔE2000 mean before '
                       f'{_num(ph.get("delta_e2000_mean_before"))}, after {_num(ph.get("delta_e2000_mean_after"))}</span></h4>')
            figs = [f'<figure><img src="{src(imgs[k])}" alt="{esc(k)}"><figcaption>{esc(k)}</figcaption></figure>'
                    for k in ("reference", "before", "after") if k in imgs]
            if figs:
                out.append('<div class="photo">' + "".join(figs) + "</div>")
    if pr.get("turntable"):
        out.append(f'<div class="strip"><img src="{src(pr["turntable"])}" alt="turntable"></div>')
    for n in pr.get("notes", []):
        out.append(f'<p class="note">{esc(n)}</p>')
    out.append("</section>")
    return "\n".join(out)


def render_index(report: dict) -> str:
    """The page as a string (no file access)."""
    s = report["summary"]
    st = report["settings"]
    verdict = '<span class="pass">PASS</span>' if s["pass"] else '<span class="fail">FAIL</span>'
    head = "".join(f'<th data-key="{k}" data-type="{t}">{esc(label)}</th>' for k, label, t in _COLS)
    body = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        '<meta http-equiv="Content-Security-Policy" content="default-src \'none\'; img-src \'self\' file: data:; '
        'style-src \'unsafe-inline\'; script-src \'unsafe-inline\'">',
        "<title>lookdev validation report</title>", f"<style>{CSS}</style></head><body>",
        f"<h1>lookdev validation report {verdict}</h1>",
        f'<p class="meta">{esc(report.get("created"))} — lookdev {esc(st.get("lookdev"))}, quality '
        f'{esc(st.get("quality"))}, resolution ×{esc(st.get("scale"))}; max ΔE2000 {esc(st.get("max_delta_e"))} '
        f'(fit), {esc(st.get("max_holdout_delta_e"))} (holdout); presets {esc(st.get("presets_dir"))}</p>',
        f'<p id="counts">{s["photos_passed"]} of {s["photos"]} photos passed, {s["photos_failed"]} failed, '
        f'{s["photos_errored"]} photo errors, {s["packets_errored"]} of {s["packets"]} packets with errors; '
        f'{s["rendered"]} packets rendered, {s["cached"]} from cache, {s["seconds"]:.1f} s.</p>',
        '<p class="meta">Pass: mean CIEDE2000 inside the mask at most the threshold of the photo\'s role. '
        'Click a column to sort; rows start sorted worst first.</p>',
        f'<table id="summary"><thead><tr>{head}</tr></thead><tbody>',
        *_summary_rows(report), "</tbody></table>",
    ]
    for pi, pk in enumerate(report["packets"]):
        body.append(_packet_section(pi, pk, st.get("colorbar", "colorbar.svg")))
    if report.get("presets"):
        body.append("<h2>Presets</h2>")
        body += [_preset_section(k, pr) for k, pr in enumerate(report["presets"])]
    body.append(f"<script>{JS}</script></body></html>")
    return "\n".join(body)


def write_index(report: dict, outdir: Path) -> Path:
    """Write REPORTDIR/index.html atomically."""
    return atomic_write_text(Path(outdir) / "index.html", render_index(report))
