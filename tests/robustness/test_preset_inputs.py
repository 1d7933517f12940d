"""Bad presets: one error line naming the file, the key and (for numbers) the range; exit 2."""
from __future__ import annotations

import math

import pytest

from .conftest import _preset_dict, assert_check_fail, assert_error, run_cli, write_toml


def _with(**sections):
    d = _preset_dict()
    for k, v in sections.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            d[k] = {**d[k], **v}
        else:
            d[k] = v
    return d


@pytest.mark.parametrize("data, key, extra", [
    ({**_preset_dict(), "format": "lookdev-material/2"}, "format", "unsupported"),
    ({k: v for k, v in _preset_dict().items() if k != "format"}, "format", "missing"),
    ({k: v for k, v in _preset_dict().items() if k != "name"}, "name", "missing"),
    ({**_preset_dict(), "name": "Grape Green"}, "name", "[a-z0-9._-]"),
    ({**_preset_dict(), "units": "feet"}, "units", "mm"),
    (_with(diffuse={"colour": [0.5, 0.5, 0.5]}), "diffuse.colour", "did you mean 'color'"),
    (_with(scatter={"distanse": 3.0}), "scatter.distanse", "did you mean 'distance'"),
    ({**_preset_dict(), "scater": {"distance": 1.0}}, "scater", "did you mean 'scatter'"),
    (_with(diffuse={"color": [0.5, 0.5]}), "diffuse.color", "3 numbers"),
    (_with(diffuse={"color": "red"}), "diffuse.color", "3 numbers"),
    (_with(diffuse={"color": [0.5, "x", 0.5]}), "diffuse.color[1]", "number"),
    (_with(diffuse={"color": [0.5, 1.5, 0.5]}), "diffuse.color[1]", "<= 1.0"),
    (_with(diffuse={"color": [-0.1, 0.5, 0.5]}), "diffuse.color[0]", ">= 0.0"),
    (_with(diffuse={"color": [math.nan, 0.5, 0.5]}), "diffuse.color[0]", "finite"),
    (_with(scatter={"distance": math.inf}), "scatter.distance", "finite"),
    (_with(scatter={"distance": -1.0}), "scatter.distance", ">= 0.0"),
    (_with(scatter={"amount": 1000.0}), "scatter.amount", "<= 100.0"),
    (_with(scatter={"amount": True}), "scatter.amount", "number"),
    (_with(scatter={"amount": "1.0"}), "scatter.amount", "number"),
    (_with(reflection={"ior": 0.5}), "reflection.ior", ">= 1.0"),
    (_with(specular={"roughness": 0.0}), "specular.roughness", "> 0.0"),
    (_with(gummi={"falloff": [0.1, -0.2, 0.3]}), "gummi.falloff[1]", ">= 0.0"),
    (_with(diffuse=[1, 2, 3]), "diffuse", "table"),
    (_with(primvars={"scatter": 3}), "primvars.scatter", "string"),
    (_with(primvars={"colour": "x"}), "primvars.colour", "unknown"),
    ({**_preset_dict(), "provenance": "me"}, "provenance", "table"),
])
def test_bad_preset(tmp_path, data, key, extra):
    f = write_toml(tmp_path / "bad.toml", data)
    rc, out, err = run_cli(["presets", "check", f])
    line = assert_check_fail(rc, out, err, str(f), f": {key}:")
    assert extra in line, line


def test_malformed_and_binary_presets(tmp_path):
    for name, blob in (("a.toml", b'format = "lookdev-material/1"\nname = \n'), ("b.toml", b"\x00\x01\xff" * 30),
                       ("c.toml", b"[diffuse\ncolor=[1,1,1]\n"), ("d.toml", b"")):
        f = tmp_path / name
        f.write_bytes(blob)
        rc, out, err = run_cli(["presets", "check", f])
        assert_check_fail(rc, out, err, str(f))


def test_presets_check_lists_every_failure_and_good_ones(tmp_path, base):
    bad = write_toml(tmp_path / "bad.toml", _with(scatter={"amount": -1.0}))
    rc, out, err = run_cli(["presets", "check", base["preset"], bad, tmp_path / "missing.toml"])
    assert rc == 2 and "Traceback" not in err
    fails = [ln for ln in err.splitlines() if ln.startswith("FAIL")]
    assert len(fails) == 2 and "scatter.amount" in fails[0] and "missing.toml" in fails[1], err
    assert "food" in out  # the good one is still listed


def test_rich_markup_in_user_text_is_printed_verbatim(tmp_path, packet):
    """Descriptions are user text: '[/]' or '[bold]' must not be parsed as rich markup (it used to crash)."""
    f = write_toml(tmp_path / "m.toml", {**_preset_dict(), "description": "[/] closing [bold]tag[/bold] [[x]]"})
    rc, out, err = run_cli(["presets", "check", f])
    assert rc == 0 and "Traceback" not in err, err
    from .conftest import edit_packet

    edit_packet(packet, lambda d: d.update(description="[/] oops [red]x"))
    rc, out, err = run_cli(["packet", "check", packet])
    assert rc == 0 and "[/] oops [red]x" in out, (out, err)


def test_render_with_bad_bound_preset(packet, tmp_path):
    f = write_toml(tmp_path / "bad.toml", _with(scatter={"distance": -2.0}))
    rc, out, err = run_cli(["render", packet, "--photo", "key", "--bind", f"food={f}", "-o", tmp_path / "r.exr"])
    assert_error(rc, err, str(f), "scatter.distance", ">= 0.0")
    rc, out, err = run_cli(["render", packet, "--photo", "key", "--bind", "nosuchslot=" + str(f), "-o", tmp_path / "r.exr"])
    assert_error(rc, err, "--bind", "nosuchslot")
    rc, out, err = run_cli(["render", packet, "--photo", "key", "--bind", "food", "-o", tmp_path / "r.exr"])
    assert_error(rc, err, "--bind")
    assert not (tmp_path / "r.exr").exists()


def test_fit_with_bad_start_preset(packet, tmp_path):
    f = write_toml(tmp_path / "bad.toml", _with(diffuse={"color": [2.0, 0.0, 0.0]}))
    rc, out, err = run_cli(["fit", packet, "--preset", f, "-o", tmp_path / "fit", "--max-steps", "1"])
    assert_error(rc, err, str(f), "diffuse.color[0]")
    rc, out, err = run_cli(["fit", packet, "--preset", tmp_path / "nope.toml", "-o", tmp_path / "fit"])
    assert_error(rc, err, "nope.toml", "not found")
    rc, out, err = run_cli(["fit", packet, "--preset", f, "-o", tmp_path / "fit", "--params", "diffuse.colr"])
    assert_error(rc, err, "--params")
    assert not (tmp_path / "fit").exists() or not any((tmp_path / "fit").iterdir())


def test_fit_rejects_bad_numbers(packet, base, tmp_path):
    for extra, key in ((["--max-steps", "0"], "--max-steps"), (["--resolution", "0"], "--resolution"),
                       (["--resolution", "nan"], "--resolution"), (["--resolution", "-1"], "--resolution")):
        rc, out, err = run_cli(["fit", packet, "--preset", base["preset"], "-o", tmp_path / "fit", *extra])
        assert_error(rc, err, key)


def test_render_rejects_bad_resolution(packet, presets, tmp_path):
    for r in ("0", "-1", "nan", "inf", "1e6"):
        rc, out, err = run_cli(["render", packet, "--photo", "key", "--presets", presets, "-o", tmp_path / "r.exr",
                                "--resolution", r, "--quality", "draft"])
        assert_error(rc, err, "--resolution")
    assert not (tmp_path / "r.exr").exists()


def test_variants_bad_inputs(tmp_path, base):
    bad = write_toml(tmp_path / "bad.toml", _with(gummi={"amount": -1.0}))
    rc, out, err = run_cli(["variants", bad, "--to", "cooked", "-o", tmp_path / "v"])
    assert_error(rc, err, str(bad), "gummi.amount")
    rc, out, err = run_cli(["variants", base["preset"], "--to", "cooked", "--steps", "0", "-o", tmp_path / "v"])
    assert_error(rc, err, "--steps")
    rules = tmp_path / "rules.toml"
    rules.write_text("[cooked]\nbrowning = -1\n")
    rc, out, err = run_cli(["variants", base["preset"], "--to", "cooked", "--rules", rules, "-o", tmp_path / "v"])
    assert_error(rc, err, "rules.toml", "cooked.browning")
    rules.write_text("[cooked\n")
    rc, out, err = run_cli(["variants", base["preset"], "--to", "cooked", "--rules", rules, "-o", tmp_path / "v"])
    assert_error(rc, err, "rules.toml")
    rc, out, err = run_cli(["variants", base["preset"], "--to", "cooked", "--size", "0", "-o", tmp_path / "v"])
    assert_error(rc, err, "--size")


def test_variants_never_overwrite_the_input(tmp_path, base):
    import shutil

    src = tmp_path / "v" / "food-cooked-100.toml"  # the file the t=1 variant of 'food' would be written to
    src.parent.mkdir()
    shutil.copy(base["preset"], src)
    before = src.read_bytes()
    rc, out, err = run_cli(["variants", src, "--to", "cooked", "--steps", "1", "-o", tmp_path / "v"])
    assert_error(rc, err, "food-cooked-100.toml", "overwrite")
    assert src.read_bytes() == before
