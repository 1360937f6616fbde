"""Feature-preserving smoothing of a triangle surface: bilateral normal filtering.

SDS leaves small bumps on surfaces that should be flat or evenly curved. Bilateral normal
filtering (Zheng et al. 2011, "Bilateral normal filtering for mesh denoising") smooths each face's
normal with those of the faces around it, weighted by distance and by how similar the normals
already are, so that flat and gently curved regions are smoothed and creases (a cube's edges, a
pyramid's apex) are kept. The vertices are then moved to fit the filtered normals (Sun et al.
2007's iterative update). Where that update would make the surface pass through itself, those
vertices keep their old positions, so a surface that did not intersect itself still does not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class DenoiseResult:
    vertices: np.ndarray  # [V, 3] float64
    reverted_vertices: int  # vertices put back to their input positions to avoid self-intersections
    gave_up: bool  # True: self-intersections stayed after the reverts, so the input is returned unchanged


def face_normals_areas_centroids(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit normals [F, 3], areas [F] and centroids [F, 3] of the faces [F, 3] of vertices [V, 3]."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    cross = np.cross(b - a, c - a)
    double_area = np.linalg.norm(cross, axis=1)
    return cross / np.maximum(double_area, 1e-30)[:, None], 0.5 * double_area, (a + b + c) / 3.0


def faces_sharing_a_vertex(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """All ordered pairs (i, j), i ≠ j, of faces [F, 3] that share at least one vertex: two index arrays [P]."""
    import scipy.sparse as sp

    n = len(faces)
    incidence = sp.csr_matrix((np.ones(3 * n), (np.repeat(np.arange(n), 3), faces.ravel())), shape=(n, num_vertices))
    shared = (incidence @ incidence.T).tocoo()
    keep = shared.row != shared.col
    return shared.row[keep].astype(np.int64), shared.col[keep].astype(np.int64)


def bilateral_filtered_normals(
    vertices: np.ndarray, faces: np.ndarray, iterations: int, sigma_normal: float
) -> np.ndarray:
    """Face normals [F, 3] after ``iterations`` rounds of bilateral filtering over the faces that share a vertex.

    Each round: n_i ← normalise(A_i n_i + Σ_j A_j W_s(|c_i − c_j|) W_r(|n_i − n_j|) n_j), with Gaussian
    W_s (σ: the mean distance between neighbouring centroids) and W_r (σ = ``sigma_normal``), A the
    face areas and c the centroids of the input surface.
    """
    import scipy.sparse as sp

    normals, areas, centroids = face_normals_areas_centroids(vertices, faces)
    i, j = faces_sharing_a_vertex(faces, len(vertices))
    if len(i) == 0:
        return normals
    d2 = np.sum((centroids[i] - centroids[j]) ** 2, axis=1)
    sigma_s2 = max(float(np.mean(np.sqrt(d2))) ** 2, 1e-30)
    spatial = areas[j] * np.exp(-d2 / (2 * sigma_s2))
    for _ in range(iterations):
        similar = np.exp(-np.sum((normals[i] - normals[j]) ** 2, axis=1) / (2 * sigma_normal**2))
        weights = sp.csr_matrix((spatial * similar, (i, j)), shape=(len(faces), len(faces)))
        summed = weights @ normals + areas[:, None] * normals
        normals = summed / np.maximum(np.linalg.norm(summed, axis=1, keepdims=True), 1e-30)
    return normals


def fit_vertices_to_normals(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, iterations: int) -> np.ndarray:
    """Vertices [V, 3] moved so that the faces [F, 3] turn towards the target normals [F, 3].

    Each round moves every vertex by the mean, over its faces, of n (n · (c − x)): the step that
    puts it on the plane through the face's current centroid c with the target normal n.
    """
    v = np.array(vertices, dtype=np.float64)
    counts = np.bincount(faces.ravel(), minlength=len(v)).astype(np.float64)
    for _ in range(iterations):
        centroids = v[faces].mean(axis=1)  # [F, 3]
        step = np.zeros_like(v)
        for corner in range(3):
            idx = faces[:, corner]
            offset = np.sum(normals * (centroids - v[idx]), axis=1, keepdims=True) * normals  # [F, 3]
            for axis in range(3):
                step[:, axis] += np.bincount(idx, weights=offset[:, axis], minlength=len(v))
        v += step / np.maximum(counts, 1.0)[:, None]
    return v


def denoise_surface(
    vertices: np.ndarray, faces: np.ndarray, iterations: int = 20, sigma_normal: float = 0.2, max_revert_rounds: int = 5
) -> DenoiseResult:
    """Bilateral normal filtering (``iterations`` rounds), then as many rounds of the vertex update.

    Vertices of faces that the update made intersect other faces are put back where they were;
    after ``max_revert_rounds`` rounds that still leave intersections the input is returned.
    """
    from meshfusion.mesh.intersect import revert_self_intersections

    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if iterations <= 0 or len(faces) == 0:
        return DenoiseResult(vertices.copy(), 0, False)
    normals = bilateral_filtered_normals(vertices, faces, iterations, sigma_normal)
    moved = fit_vertices_to_normals(vertices, faces, normals, iterations)
    out, reverted, ok = revert_self_intersections(vertices, moved, faces, max_revert_rounds)
    return DenoiseResult(out, reverted, not ok)
