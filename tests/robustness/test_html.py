"""The report page shows user text (packet, object, preset descriptions) as text, never as HTML."""
from __future__ import annotations

import json

from .conftest import _preset_dict, edit_packet, run_cli, write_toml

XSS = "<script>alert(1)</script>"
XSS2 = '"><img src=x onerror=alert(2)>'


def test_script_in_descriptions_is_escaped(packet, tmp_path):
    def mut(d):
        d["description"] = XSS + " " + XSS2
        d["objects"][0]["name"] = XSS
    edit_packet(packet, mut)
    presets = tmp_path / "presets"
    write_toml(presets / "food.toml", _preset_dict(description=XSS2 + XSS))
    out = tmp_path / "rep"
    rc, so, err = run_cli(["report", packet, "--presets", presets, "-o", out, "--quality", "draft",
                           "--resolution", "0.5"])
    # the photos are lookdev's own draft renders of these very preset values: every photo passes
    assert rc == 0 and "Traceback" not in err, (rc, err[-3000:])
    html = (out / "index.html").read_text("utf-8")
    assert XSS not in html and "<img src=x" not in html
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    rep = json.loads((out / "report.json").read_text())
    assert rep["packets"][0]["description"].startswith(XSS)  # the data keeps the text as written
