"""One-sided faces seen from behind in the bake (pipeline.bake.raster.NearSide).

A thin twig is a closed tube of one-sided bark faces. The cluster's angle bound hands its sides to
different planes, so a billboard may carry the tube's far side without its near side: rasterised
as is, its view shows the tube's inside (back transfer 0, a black twig). The near-side rule lets
the twig's other faces (sharing a vertex) stand in where they lie in front.

Oracle: a brute-force ray cast (float64 Moller-Trumbore, every ray against every face of the whole
closed tube) from each covered sample's centre towards the viewer's side: the nearest face it meets
is what the original, depth-tested per pixel, shows there. The plain rasteriser must disagree with
it (the test can fail) and the near-side rule agree."""
import numpy as np
import pytest

from pipeline.bake.raster import CellGrid, NearSide, rasterize_billboard
from pipeline.bake.stage import BakeSettings, bake_textures
from pipeline.model import Billboard, BillboardCloud, Material, Plant
from pipeline.model import Transfer
from pipeline.sh import clamped_cosine_coeffs


def tube(sides: int = 5, length: float = 1.0, radius: float = 0.02, segments: int = 4,
         centre=(0.0, 0.0, 0.0), twist: float = 0.3):
    """A closed prism along X (outward winding, end caps): positions (V, 3), faces (F, 3)."""
    ang = twist + 2.0 * np.pi * np.arange(sides) / sides
    ring = np.stack([np.zeros(sides), radius * np.cos(ang), radius * np.sin(ang)], 1)
    xs = np.linspace(-length / 2, length / 2, segments + 1)
    pos = np.concatenate([ring + [x, 0.0, 0.0] for x in xs])
    faces = []
    for s in range(segments):
        for k in range(sides):
            a, b = s * sides + k, s * sides + (k + 1) % sides
            c, d = a + sides, b + sides
            faces += [[a, b, d], [a, d, c]]
    c0, c1 = len(pos), len(pos) + 1
    pos = np.concatenate([pos, [[xs[0], 0, 0], [xs[-1], 0, 0]]])
    last = segments * sides
    for k in range(sides):
        faces.append([c0, (k + 1) % sides, k])
        faces.append([c1, last + k, last + (k + 1) % sides])
    faces = np.asarray(faces, np.int32)
    p = pos[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    outward = np.einsum("fc,fc->f", n, p.mean(1) * [0.5, 1.0, 1.0])
    assert (outward > 0).all(), "the tube's faces are wound outward"
    return pos + np.asarray(centre, np.float64), faces


def twig_plant(tubes) -> Plant:
    pos, faces, off = [], [], 0
    for p, f in tubes:
        pos.append(p)
        faces.append(f + off)
        off += len(p)
    faces = np.concatenate(faces).astype(np.int32)
    bark = Material("bark", base_color=np.array([0.4, 0.3, 0.2, 1.0], np.float32), role="bark")
    return Plant("twigs", np.concatenate(pos), faces, np.zeros((len(faces), 3, 2), np.float32),
                 np.zeros(len(faces), np.int32), [bark])


def _billboard(plant, faces, normal=(0.0, 0.0, 1.0)):
    n = np.asarray(normal, np.float64)
    u = np.array([1.0, 0.0, 0.0])
    v = np.cross(n, u)
    p = plant.positions[plant.faces[faces]].reshape(-1, 3)
    lo_u, hi_u = (p @ u).min() - 0.01, (p @ u).max() + 0.01
    lo_v, hi_v = (p @ v).min() - 0.01, (p @ v).max() + 0.01
    origin = lo_u * u + lo_v * v
    return Billboard(normal=n, offset=0.0, origin=origin, axis_u=u, axis_v=v,
                     size=np.array([hi_u - lo_u, hi_v - lo_v]), faces=np.asarray(faces, np.int64),
                     max_error=0.05)


def _sample_centres(bb, grid, texels):
    """(T, n, 3) world positions of each texel's sample centres on the billboard plane."""
    ss = grid.ss
    row, col = np.divmod(texels, grid.cell_w)
    sy, sx = np.divmod(np.arange(ss * ss), ss)
    x = (col[:, None] * ss + sx[None] + 0.5) / ss
    y = (row[:, None] * ss + sy[None] + 0.5) / ss
    u = (x - grid.pad) / grid.w * bb.size[0]
    v = (1.0 - (y - grid.pad) / grid.h) * bb.size[1]
    return bb.origin + u[..., None] * bb.axis_u + v[..., None] * bb.axis_v


def _nearest_face(plant, origins, direction):
    """Brute force: (N,) the face of ``plant`` a ray from far along -direction towards +direction
    meets first, i.e. the face nearest to a viewer at +infinity * direction (-1: none)."""
    tri = plant.positions[plant.faces]  # (F, 3, 3)
    d = -np.asarray(direction, np.float64)
    o = origins + 10.0 * np.asarray(direction, np.float64)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    h = np.cross(d, e2)
    a = np.einsum("fc,fc->f", e1, h)
    ok = np.abs(a) > 1e-15
    f = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
    s = o[:, None, :] - tri[None, :, 0]
    uu = f * np.einsum("nfc,fc->nf", s, h)
    q = np.cross(s, e1[None])
    vv = f * (q @ d)
    t = f * np.einsum("fc,nfc->nf", e2, q)
    hit = ok & (uu >= 0) & (vv >= 0) & (uu + vv <= 1) & (t > 0)
    t = np.where(hit, t, np.inf)
    best = t.argmin(1)
    return np.where(np.isfinite(t.min(1)), best, -1)


@pytest.mark.parametrize("sides", [3, 5, 8])
def test_a_billboard_with_the_far_side_of_a_twig_shows_its_near_side(sides):
    plant = twig_plant([tube(sides=sides)])
    fn = plant.face_normals()
    ns = NearSide(plant.faces, np.ones(plant.n_faces, bool), fn)
    for view, sign in ((0, 1.0), (1, -1.0)):
        # the billboard carries only the faces turned away from this view (as after a split)
        far = np.flatnonzero(fn[:, 2] * sign < -0.3)
        bb = _billboard(plant, far)
        grid = CellGrid(96, 12, 2, 4)
        plain = rasterize_billboard(plant, bb, grid)
        fixed = rasterize_billboard(plant, bb, grid, near_side=ns)
        assert np.array_equal(plain[0], fixed[0]), "coverage comes from the billboard's faces alone"
        texels = fixed[0]
        centres = _sample_centres(bb, grid, texels)
        pb, fb = plain[1 + view], fixed[1 + view]
        covered = fb.face >= 0
        assert np.array_equal(covered, pb.face >= 0)
        want = _nearest_face(plant, centres[covered], bb.normal * sign)
        got, before = fb.face[covered], pb.face[covered]
        assert (fn[before] @ bb.normal * sign < 0).all(), "as rasterised: the tube's inside"
        assert (want >= 0).mean() > 0.97
        seen = want >= 0
        assert (fn[got[seen]] @ bb.normal * sign > 0).mean() > 0.99
        assert (got[seen] == want[seen]).mean() > 0.97, "the face the oracle's ray meets first"
        assert (before[seen] == want[seen]).mean() < 0.05


def test_two_sided_and_facing_faces_are_left_as_they_are():
    """Two-sided faces seen from behind, and one-sided faces facing their view: unchanged."""
    plant = twig_plant([tube(sides=6), tube(sides=6, centre=(0.0, 0.2, 0.0))])
    fn = plant.face_normals()
    one_sided = np.ones(plant.n_faces, bool)
    one_sided[plant.n_faces // 2:] = False  # the second tube stands for two-sided leaf faces
    ns = NearSide(plant.faces, one_sided, fn)
    own = np.flatnonzero((fn[:, 2] < -0.3) & ~one_sided | (fn[:, 2] > 0.3) & one_sided)
    bb = _billboard(plant, own)
    grid = CellGrid(96, 24, 2, 4)
    plain = rasterize_billboard(plant, bb, grid)
    fixed = rasterize_billboard(plant, bb, grid, near_side=ns)
    a, b = plain[1], fixed[1]  # the front view: every winner faces it or is two-sided
    assert np.array_equal(a.face, b.face) and np.array_equal(a.bary, b.bary)
    a, b = plain[2], fixed[2]  # the back view: the one-sided tube's winners give way, not the leaves
    two = (a.face >= 0) & ~one_sided[np.maximum(a.face, 0)]
    assert two.sum() > 1000 and np.array_equal(a.face[two], b.face[two])
    assert (a.face[(a.face >= 0) & ~two] != b.face[(a.face >= 0) & ~two]).mean() > 0.9


def test_the_bake_shows_a_split_twig_lit():
    """Through bake_textures: a twig whose far side alone is a billboard bakes the near side's
    transfer (lobe transfer: side 0 bright, the one-sided back 0), not the inside's zero."""
    plant = twig_plant([tube(sides=5, radius=0.03)])
    fn = plant.face_normals()
    radial = plant.positions * [0.0, 1.0, 1.0]
    radial[np.linalg.norm(radial, axis=1) < 1e-9] = [1.0, 0.0, 0.0]  # the caps' centres
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    front = np.stack([clamped_cosine_coeffs(n, 3) for n in radial])  # (V, 9), DC > 0
    coeffs = np.zeros((plant.n_vertices, 2, 3, 9), np.float32)
    coeffs[:, 0] = front[:, None, :]  # side 1 (bark's back, inside the twig) stays 0
    tr = Transfer(coeffs, 3, [], samples=0, backend="analytic")
    far = np.flatnonzero(fn[:, 2] < -0.3)
    cloud = BillboardCloud([_billboard(plant, far)], np.zeros(0, np.int32), None, 0.02)
    dc = {}
    for on in (False, True):
        baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=120, sh_scale=1,
                                                             full_chain=False, near_side=on))
        a = baked.atlases[0]
        covered = a.color[0][..., 3] >= 0.5
        dc[on] = float(a.sh[0][0][covered][:, 0].mean())
    assert dc[True] > 0.2 and dc[False] < 0.25 * dc[True]
