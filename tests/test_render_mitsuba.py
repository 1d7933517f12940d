"""lookdev's direct lighting against Mitsuba 3 (a physically based renderer), every light kind.

Lambertian objects (a sphere, a small sphere casting a shadow, an open ground plane), Mitsuba's
``diffuse`` BSDF with the ``path`` integrator at max_depth 2 (direct light only), against
lookdev with Lambertian presets. Pass: mean CIEDE2000 < 1.0 over lit pixels and < 2.5 over
all covered pixels, per light kind.
"""
import pytest
import trimesh

from lookdev.io.packet import load_packet
from lookdev.io.preset import preset_from_dict
from lookdev.tools.rendering import RenderCache, render
from lookdev.extras.synth import SynthObject, SynthPhoto, write_packet

H = W = 48
LIGHTS = {
    "rect": {"kind": "rect", "position": [40.0, 50.0, 40.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
             "size": [20.0, 20.0], "color": [1.0, 1.0, 1.0], "intensity": 30.0},
    "sphere": {"kind": "sphere", "position": [-35.0, 45.0, 30.0], "size": [5.0], "color": [1.0, 0.9, 0.8], "intensity": 110.0},
    "point": {"kind": "point", "position": [30.0, 40.0, 40.0], "color": [1.0, 1.0, 1.0], "intensity": 8000.0},
    "distant": {"kind": "distant", "direction": [-0.4, -0.8, -0.45], "color": [1.0, 1.0, 1.0], "intensity": 2.0},
    "dome": {"kind": "dome", "color": [0.9, 0.95, 1.0], "intensity": 0.6},
}
ALBEDO = {"food": [0.7, 0.5, 0.3], "board": [0.5, 0.5, 0.5]}


@pytest.fixture(scope="module")
def packet_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mitsuba-lambert")
    ball = trimesh.creation.icosphere(4, radius=10.0)
    pebble = trimesh.creation.icosphere(3, radius=4.0)
    pebble.apply_translation([13.0, -6.0, 6.0])
    plane = trimesh.Trimesh(vertices=[[-60, -10, -60], [60, -10, -60], [60, -10, 60], [-60, -10, 60]],
                            faces=[[0, 2, 1], [0, 3, 2]], process=False)
    cam = {"position": [0.0, 28.0, 70.0], "look_at": [0.0, -3.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 32.0}
    photos = [SynthPhoto(k, cam, [L], size=(H, W)) for k, L in LIGHTS.items()]
    objs = [SynthObject("ball", ball, "food"), SynthObject("pebble", pebble, "food"), SynthObject("plane", plane, "board")]
    return write_packet(folder, "mitsuba-lambert", objs, photos)


def _mitsuba(packet_dir, photo):
    from lookdev.extras.mitsuba_bridge import photo_to_mitsuba_dict, render_mitsuba

    bsdfs = {s: {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": a}}}
             for s, a in ALBEDO.items()}
    d = photo_to_mitsuba_dict(packet_dir, photo, bsdfs=bsdfs, integrator={"type": "path", "max_depth": 2}, spp=256)
    return render_mitsuba(d, spp=256, seed=1)


@pytest.fixture(scope="module")
def cache():
    return RenderCache()


@pytest.mark.parametrize("kind", list(LIGHTS))
def test_direct_light_matches_mitsuba(packet_dir, cache, kind, mitsuba_errors):
    presets = {s: preset_from_dict({"format": "lookdev-material/1", "name": s, "diffuse": {"color": a}})
               for s, a in ALBEDO.items()}
    pk = load_packet(packet_dir)
    ours = render(pk, kind, presets, quality="final", cache=cache)
    ref = _mitsuba(packet_dir, kind)
    mean_lit, mean_all, lit, covered = mitsuba_errors(ref, ours)
    from lookdev.extras.mitsuba_bridge import ensure_variant
    print(f"{kind} (mitsuba {ensure_variant()}): mean dE2000 lit {mean_lit:.3f} all {mean_all:.3f} "
          f"({lit.sum()} lit / {covered.sum()} px)")
    assert lit.sum() > 200
    assert mean_lit < 1.0, (kind, mean_lit)
    assert mean_all < 2.5, (kind, mean_all)
