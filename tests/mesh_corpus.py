"""The mesh-quality regression corpus (issue 3 item 6), generated, seeded, small.

Each case is a broken input plus what must come out of clean_mesh: its genus, its number of
components, and a fine mesh of the intended shape to measure the error against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass
class Case:
    name: str
    mesh: trimesh.Trimesh  # the broken input
    intended: trimesh.Trimesh  # the shape the input stands for (fine)
    genus: int  # total genus of the output (sum over components)
    components: int
    max_faces_out: int | None = None  # e.g. a cube must come out with tens of faces
    defect_free: trimesh.Trimesh | None = None  # the input without its defects (None: the input)
    fill_allowance: float = 0.0  # extra error allowed (fraction of the bound) for guessed surface


def sphere(r=0.5, subdiv=4, center=(0, 0, 0)) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=r)
    m.apply_translation(center)
    return m


def _remove_patch(mesh: trimesh.Trimesh, n_faces: int, seed_face: int = 0) -> trimesh.Trimesh:
    """Remove n_faces connected faces grown breadth-first from seed_face (a hole)."""
    adj = mesh.face_adjacency
    nbrs = [[] for _ in range(len(mesh.faces))]
    for a, b in adj:
        nbrs[a].append(b)
        nbrs[b].append(a)
    removed, frontier = {seed_face}, [seed_face]
    while len(removed) < n_faces:
        nxt = []
        for f in frontier:
            for g in nbrs[f]:
                if g not in removed and len(removed) < n_faces:
                    removed.add(g)
                    nxt.append(g)
        frontier = nxt
    keep = np.setdiff1d(np.arange(len(mesh.faces)), list(removed))
    return trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)


def _soup(mesh: trimesh.Trimesh, seed=0) -> trimesh.Trimesh:
    """Every face with its own three vertices, faces shuffled."""
    rng = np.random.default_rng(seed)
    f = mesh.faces[rng.permutation(len(mesh.faces))]
    v = mesh.vertices[f.ravel()]
    return trimesh.Trimesh(v, np.arange(len(v)).reshape(-1, 3), process=False)


def box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return m


def _concat(*meshes) -> trimesh.Trimesh:
    """Concatenate and merge coincident vertices (so touching shapes share vertices)."""
    v = np.concatenate([m.vertices for m in meshes])
    offs = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    f = np.concatenate([m.faces + o for m, o in zip(meshes, offs)])
    m = trimesh.Trimesh(v, f, process=False)
    m.merge_vertices()
    return m


def _union(a: trimesh.Trimesh, b: trimesh.Trimesh) -> trimesh.Trimesh:
    """Exact boolean union (manifold3d) of two closed meshes."""
    import manifold3d as m3

    def man(m):
        return m3.Manifold(m3.Mesh64(vert_properties=np.array(m.vertices, dtype=np.float64), tri_verts=np.array(m.faces, dtype=np.uint64)))

    out = (man(a) + man(b)).to_mesh64()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=False)


def smooth_noise(p: np.ndarray, amp: float, seed: int) -> np.ndarray:
    """A smooth random field: a few random sinusoids (the bumps of a neural-field surface)."""
    rng = np.random.default_rng(seed)
    out = np.zeros(p.shape[:-1])
    for _ in range(8):
        k = rng.normal(size=3) * 6.0
        out += np.sin(p @ k + rng.uniform(0, 2 * np.pi))
    return amp * out / np.sqrt(8)


def marching_cubes_mesh(sdf_fn, res: int, half: float = 0.75, noise: float = 0.0, jitter: float = 0.0, seed: int = 0):
    """Marching cubes of sdf + smooth noise + per-voxel jitter on a res^3 grid over [-half, half]^3."""
    from skimage.measure import marching_cubes

    x = np.linspace(-half, half, res)
    p = np.stack(np.meshgrid(x, x, x, indexing="ij"), axis=-1)  # [R, R, R, 3]
    s = sdf_fn(p)
    if noise:
        s = s + smooth_noise(p, noise, seed)
    if jitter:
        s = s + np.random.default_rng(seed + 1).normal(0, jitter, s.shape)
    v, f, _, _ = marching_cubes(s, 0.0, spacing=(x[1] - x[0],) * 3)
    # skimage's triangles wind inward for a negative-inside SDF: flip to outward
    return trimesh.Trimesh(v - half, f[:, ::-1], process=False)


def sphere_sdf(p, r=0.5):
    return np.linalg.norm(p, axis=-1) - r


def torus_sdf(p, R=0.35, r=0.15):
    q = np.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2) - R  # axis along z
    return np.sqrt(q**2 + p[..., 2] ** 2) - r


def torus_mesh(R=0.35, r=0.15) -> trimesh.Trimesh:
    return trimesh.creation.torus(major_radius=R, minor_radius=r, major_sections=96, minor_sections=48)


CASE_NAMES = [
    "triangle_soup", "hole_1", "hole_6", "hole_40", "hole_200", "flipped_5pct", "floaters",
    "boxes_sharing_edge", "nonmanifold_vertex", "degenerate_duplicate", "overlapping_spheres",
    "noisy_mc_sphere_0", "noisy_mc_sphere_1", "noisy_mc_torus", "dense_cube",
]


def corpus() -> list[Case]:
    cases = []
    s4 = sphere(subdiv=4)  # 5120 faces
    fine_sphere = sphere(subdiv=5)
    cases.append(Case("triangle_soup", _soup(sphere(subdiv=3)), fine_sphere, 0, 1, defect_free=sphere(subdiv=3)))
    for k in (1, 6, 40, 200):
        # a 200-face hole is 4% of the sphere: its cap is a guess (bi-Laplacian), allowed 0.5 bound
        cases.append(Case(f"hole_{k}", _remove_patch(s4, k, seed_face=17), fine_sphere, 0, 1, defect_free=s4,
                          fill_allowance=0.5 if k >= 200 else 0.0))
    rng = np.random.default_rng(3)
    f = s4.faces.copy()
    flip = rng.random(len(f)) < 0.05
    f[flip] = f[flip][:, ::-1]
    cases.append(Case("flipped_5pct", trimesh.Trimesh(s4.vertices, f, process=False), fine_sphere, 0, 1, defect_free=s4))
    floaters = [sphere(0.03, 1, c) for c in ((0.9, 0, 0), (0, 0.9, 0.2), (-0.8, -0.5, 0), (0.1, 0.1, 0.1), (0.6, 0.6, 0.6))]
    cases.append(Case("floaters", _concat(s4, *floaters), fine_sphere, 0, 1, defect_free=s4))
    a, b = box((0, 0, 0), (1, 1, 1)), box((1, 1, 0), (2, 2, 1))
    cases.append(Case("boxes_sharing_edge", _concat(a, b), _concat(a, b), 0, 2, max_faces_out=60))
    c = box((1, 1, 1), (2, 2, 2))
    cases.append(Case("nonmanifold_vertex", _concat(a, c), _concat(a, c), 0, 2, max_faces_out=60))
    # degenerate (repeated index, zero-area collinear) and duplicate (same and reversed) faces
    v = np.concatenate([s4.vertices, [[0.0, 0.0, 0.9], [0.0, 0.0, 1.0], [0.0, 0.0, 1.1]]])
    n = len(s4.vertices)
    extra = np.concatenate([
        s4.faces[:50],  # duplicates
        s4.faces[50:80, ::-1],  # duplicates with reversed winding
        np.stack([s4.faces[:40, 0], s4.faces[:40, 0], s4.faces[:40, 1]], axis=1),  # repeated index
        [[n, n + 1, n + 2]],  # zero area
    ])
    cases.append(Case("degenerate_duplicate", trimesh.Trimesh(v, np.concatenate([s4.faces, extra]), process=False), fine_sphere, 0, 1, defect_free=s4))
    s_a, s_b = sphere(0.5, 4, (-0.3, 0, 0)), sphere(0.5, 4, (0.3, 0, 0))
    cases.append(Case("overlapping_spheres", _concat(s_a, s_b), _union(sphere(0.5, 5, (-0.3, 0, 0)), sphere(0.5, 5, (0.3, 0, 0))), 0, 1,
                      defect_free=_union(s_a, s_b)))
    for seed in (0, 1):
        mc = marching_cubes_mesh(sphere_sdf, 64, noise=0.004, jitter=0.002, seed=seed)
        cases.append(Case(f"noisy_mc_sphere_{seed}", mc, fine_sphere, 0, 1))
    mc = marching_cubes_mesh(torus_sdf, 72, half=0.6, noise=0.003, jitter=0.001, seed=5)
    cases.append(Case("noisy_mc_torus", mc, torus_mesh(), 1, 1))
    cube = box((-0.4, -0.4, -0.4), (0.4, 0.4, 0.4)).subdivide().subdivide().subdivide().subdivide()
    cases.append(Case("dense_cube", cube, box((-0.4, -0.4, -0.4), (0.4, 0.4, 0.4)), 0, 1, max_faces_out=40))
    return cases
