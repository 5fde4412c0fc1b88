"""Small synthetic plants for the transfer tests (built from arrays)."""
import numpy as np

from pipeline.model import Material, Plant


def quad_plant(size=1.0, normal_up=True, material=None, double_sided=False):
    p = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], float) * size
    f = np.array([[0, 2, 1], [0, 3, 2]] if normal_up else [[0, 1, 2], [0, 2, 3]], np.int32)
    m = material or Material("m", double_sided=double_sided)
    uv = np.array([[[0, 0], [1, 1], [1, 0]], [[0, 0], [0, 1], [1, 1]]], np.float32)
    return Plant("quad", p, f, uv, np.zeros(2, np.int32), [m])


def sphere_plant(subdiv=3):
    import trimesh

    s = trimesh.creation.icosphere(subdiv)
    return Plant("sphere", s.vertices.copy(), s.faces.astype(np.int32), np.zeros((len(s.faces), 3, 2), np.float32),
                 np.zeros(len(s.faces), np.int32), [Material("m")])


def leaf_material(transmittance=(0.04, 0.14, 0.02), alpha=True, seed=0):
    rng = np.random.default_rng(seed)
    tex = np.zeros((32, 32, 4), np.uint8)
    tex[..., 1] = 160
    tex[..., 3] = np.where(rng.random((32, 32)) > 0.4, 255, 0) if alpha else 255
    return Material("leaf", texture=tex, alpha_mode="MASK" if alpha else "OPAQUE", role="leaf", double_sided=True,
                    reflectance=np.array([0.05, 0.13, 0.03], np.float32),
                    transmittance=np.array(transmittance, np.float32))


def cards_plant(n=40, seed=0, material=None, with_bark=True):
    """n small square leaf cards in separate grid cells (no two intersect), random orientations,
    plus an opaque bark box below them."""
    rng = np.random.default_rng(seed)
    g = int(np.ceil(n ** (1 / 3)))
    pos, faces, uvs, fm, leaf = [], [], [], [], []
    cells = rng.permutation(g ** 3)[:n]
    for i, c in enumerate(cells):
        centre = np.array([c % g, (c // g) % g, c // (g * g)], float) + 0.5
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        half = 0.35
        corners = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) * half
        base = len(pos) * 4
        pos.append(centre + corners @ q.T)
        faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
        uvs += [[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]]
        fm += [1, 1]
        leaf += [i, i]
    p = np.concatenate(pos)
    faces = np.array(faces, np.int32)
    uvs = np.array(uvs, np.float32)
    mats = [Material("bark"), material or leaf_material()]
    if with_bark:
        b = np.array([[0, -1, 0], [g, -1, 0], [g, -1, g], [0, -1, g], [0, -0.2, 0], [g, -0.2, 0], [g, -0.2, g],
                      [0, -0.2, g]], float)
        bf = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6], [0, 4, 5], [0, 5, 1], [1, 5, 6], [1, 6, 2],
                       [2, 6, 7], [2, 7, 3], [3, 7, 4], [3, 4, 0]]) + len(p)
        p = np.concatenate([p, b])
        faces = np.concatenate([faces, bf.astype(np.int32)])
        uvs = np.concatenate([uvs, np.zeros((12, 3, 2), np.float32)])
        fm += [0] * 12
        leaf += [-1] * 12
    return Plant("cards", p, faces, uvs, np.array(fm, np.int32), mats, leaf_id=np.array(leaf, np.int32))
