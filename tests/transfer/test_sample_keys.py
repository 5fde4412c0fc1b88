"""The transfer's per-point random rotation is keyed on where a point's face sat in the loaded mesh
(pipeline/transfer/points.py sample_keys), the cleanup welds what a float32 file cannot tell
apart (pipeline/cleanup/meshlab.py WELD_RELATIVE), and the writers keep a far-off plant's
precision: the three rules that kept a rounded file from re-drawing every point's directions
(docs/transfer.md "Conditioning through files")."""
import numpy as np

from pipeline.cleanup.meshlab import CleanupSettings, cleanup_plant
from pipeline.examples.generate import write_plant
from pipeline.load.dispatch import load_plant
from pipeline.transfer import sampling
from pipeline.transfer import stage as transfer
from pipeline.transfer.points import sample_keys

from transfer_scenes import cards_plant

SETTINGS = transfer.TransferSettings(samples=64, seed=7)


def frames_by_position(plant):
    """{rounded position: frame (3, 3)} of every sample point, and the same with index keys."""
    sc = transfer.prepare_scene(plant, SETTINGS)
    pts = transfer.sample_points(plant, sc, SETTINGS)
    keyed = sampling.tangent_frames(pts.normal, SETTINGS.seed, pts.key)
    indexed = sampling.tangent_frames(pts.normal, SETTINGS.seed)
    names = [tuple(np.round(p, 9)) for p in pts.pos]
    return dict(zip(names, keyed)), dict(zip(names, indexed))


def test_a_face_lost_elsewhere_keeps_every_other_points_directions():
    """Card 5 of 40 collapses to a point (as rounding collapses a sliver): the cleanup drops its
    faces and vertices, and every later vertex moves up the list. Each other point keeps its
    frame exactly; keyed on the point's index, the later ones turned."""
    plant = cards_plant(40, seed=3)
    hurt = plant.positions.copy()
    lost = np.unique(plant.faces[plant.leaf_id == 5])
    hurt[lost] = hurt[lost[0]]
    a = cleanup_plant(plant)
    b = cleanup_plant(type(plant)(**{**plant.__dict__, "positions": hurt}))
    assert b.n_faces == a.n_faces - 2 and b.n_vertices == a.n_vertices - 4
    ka, ia = frames_by_position(a)
    kb, ib = frames_by_position(b)
    common = [p for p in kb if p in ka]
    assert len(common) >= len(kb) - 1  # the collapsed card's point is the only new one
    assert all(np.array_equal(ka[p], kb[p]) for p in common)
    assert sum(not np.array_equal(ia[p], ib[p]) for p in common) > len(common) // 2


def test_keys_name_vertices_and_extra_points_apart():
    plant = cleanup_plant(cards_plant(12, seed=1))
    faces = np.repeat(np.arange(plant.n_faces), 3)
    keys = sample_keys(plant, faces)
    assert len(np.unique(keys)) == len(keys)
    assert np.all(keys[:plant.n_vertices] % 2 == 0) and np.all(keys[plant.n_vertices:] % 2 == 1)
    # a vertex is named by the first corner that uses it
    first = np.full(plant.n_vertices, np.iinfo(np.int64).max)
    np.minimum.at(first, plant.faces.ravel(), np.arange(plant.faces.size))
    np.testing.assert_array_equal(keys[:plant.n_vertices], 2 * first)


def test_cleanup_welds_what_float32_cannot_tell_apart():
    """A new triangle on an edge of card 0 whose two corners sit 1e-9 of the plant's size off
    that edge's: the default cleanup makes them the edge's vertices; with no relative weld they
    stay apart, as an exact weld left them."""
    plant = cards_plant(8, seed=2, with_bark=False)
    p = plant.positions.copy()
    f = plant.faces.copy()
    d = plant.bounding_sphere_diameter()
    a, b = p[f[0, 0]], p[f[0, 1]]
    extra = np.array([a + [1e-9 * d, 0, 0], b + [0, 1e-9 * d, 0], a + [0, 0.05 * d, 0.05 * d]])
    base = len(p)
    p = np.concatenate([p, extra])
    f = np.concatenate([f, [[base, base + 1, base + 2]]]).astype(np.int32)
    fields = {**plant.__dict__, "positions": p, "faces": f,
              "uvs": np.concatenate([plant.uvs, plant.uvs[:1]]),
              "face_material": np.concatenate([plant.face_material, plant.face_material[:1]]),
              "double_sided": None, "leaf_id": None}
    near = type(plant)(**fields)
    welded = cleanup_plant(near)
    apart = cleanup_plant(near, CleanupSettings(weld_relative=0.0))
    assert apart.n_vertices - welded.n_vertices == 2  # the edge's two corners merge
    assert "merge_close_vertices" in welded.cleanup_report["operations"]["merge_duplicate_vertices"]["tool"]


def test_writers_keep_a_far_plant_to_its_own_precision(tmp_path):
    """At 1e4 m float32 positions are a 1e-3 m grid and 7 digits a 1e-2 m one. The glTF writer
    puts the plant's centre in the node's translation; OBJ takes the digits it is given."""
    plant = cleanup_plant(cards_plant(10, seed=4))
    far = type(plant)(**{**plant.__dict__, "positions": plant.positions + np.array([1e4, 1e4, -1e4])})
    d = plant.bounding_sphere_diameter()
    glb = load_plant(write_plant(far, tmp_path / "far.glb"))
    obj9 = load_plant(write_plant(far, tmp_path / "far9.obj", obj_digits=9))
    obj7 = load_plant(write_plant(far, tmp_path / "far7.obj"))

    def worst(loaded):
        from scipy.spatial import cKDTree  # the nearest written vertex of each original one
        return float(cKDTree(loaded.positions).query(far.positions)[0].max())

    assert worst(glb) <= 1e-6 * d
    assert worst(obj9) <= 1e-4  # 10000.xxxx: half a 1e-4 grid step on each axis
    assert worst(obj7) > 1e-3
