"""The octree hex mesh of the FE block (cellase.substrate.octree).

References are independent of the construction: brute-force geometry over all
leaf pairs (partition, 2:1 balance, point containment), exact trilinear
interpolants on both sides of every interior face, and the elastic patch test
with the real Q1-SRI assembly of cellase.substrate.fem.
"""

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from cellase.errors import GeometryError, ParameterError
from cellase.substrate import fem
from cellase.substrate.octree import OctreeMesh, octree_block

BITS = np.array(
    [(0, 0, 0), (0, 1, 0), (1, 0, 0), (0, 0, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1), (1, 1, 1)]
)
SEMI = (1.0, 0.5)
#: Two patches, one tilted, the other nearly along y (20 × 20 × 10 µm block, h = 1)
SMALL = dict(
    lo=(-10.0, -10.0, -10.0),
    hi=(10.0, 10.0, 0.0),
    centres=[[-2.0, 1.0], [3.0, -2.5]],
    semi_axes=SEMI,
    angles=[0.4, 2.0],
    h=1.0,
)
#: A clustered pair 0.6 µm apart plus a third patch; 200 × 200 × 20 µm, h = 0.5
GRADED = dict(
    lo=(-100.0, -100.0, -20.0),
    hi=(100.0, 100.0, 0.0),
    centres=[[-2.0, 1.0], [3.0, -2.5], [3.6, -2.5]],
    semi_axes=SEMI,
    angles=[0.4, 2.0, 0.1],
    h=0.5,
)


@pytest.fixture(scope="module")
def small() -> OctreeMesh:
    return octree_block(**SMALL)


@pytest.fixture(scope="module")
def graded() -> OctreeMesh:
    return octree_block(**GRADED)


def boxes(m: OctreeMesh):
    """Lower / upper corners of the leaves, in µm and on the integer lattice."""
    return m.p[:, m.t[0]], m.p[:, m.t[7]], m.ijk[:, m.t[0]], m.ijk[:, m.t[7]]


def trilinear(m: OctreeMesh, e: np.ndarray, x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Leaf e's trilinear interpolant of nodal values v at points x (k, 3), by hand."""
    blo, bhi = m.p[:, m.t[0, e]], m.p[:, m.t[7, e]]
    xi = (x.T - blo) / (bhi - blo)
    out = np.zeros(x.shape[0])
    for k, bits in enumerate(BITS):
        w = np.prod([xi[a] if bits[a] else 1.0 - xi[a] for a in range(3)], axis=0)
        out += w * v[m.t[k, e]]
    return out


def containing(m: OctreeMesh, x: np.ndarray) -> list[np.ndarray]:
    """Brute force: the leaves whose closed box contains each point."""
    blo, bhi, _, _ = boxes(m)
    inside = np.all((x.T[:, :, None] >= blo[:, None, :]) & (x.T[:, :, None] <= bhi[:, None, :]), 0)
    return [np.flatnonzero(row) for row in inside]


# -- 1. partition and local order -----------------------------------------------------------


@pytest.mark.parametrize("case", ["small", "graded"])
def test_leaves_partition_the_block(case, request):
    m = request.getfixturevalue(case)
    blo, bhi, ilo, ihi = boxes(m)
    lo, hi = m.lo, m.hi
    assert np.all(bhi > blo) and np.all(blo >= lo[:, None]) and np.all(bhi <= hi[:, None])
    assert np.prod(bhi - blo, axis=0).sum() == pytest.approx(np.prod(hi - lo), rel=1e-13)
    for k, bits in enumerate(BITS):  # axis-parallel boxes, corners in init_tensor order
        np.testing.assert_array_equal(m.p[:, m.t[k]], np.where(bits[:, None], bhi, blo))
    # cubes of edge (root edge) / 2**level
    edge = (m.hi - m.lo) / np.array(m.roots)
    np.testing.assert_allclose(bhi - blo, edge[:, None] / 2.0**m.level, rtol=1e-12)
    # no two leaves overlap (pairwise intersection volume on the integer lattice)
    ne = m.n_elements
    for s in range(0, ne, 512):
        ov = np.minimum(ihi[:, s : s + 512, None], ihi[:, None, :]) - np.maximum(
            ilo[:, s : s + 512, None], ilo[:, None, :]
        )
        vol = np.prod(np.maximum(ov, 0), axis=0)
        vol[np.arange(vol.shape[0]), np.arange(s, s + vol.shape[0])] = 0
        assert vol.max() == 0
    # random points: in exactly one leaf, the one locate() returns
    rng = np.random.default_rng(3)
    x = lo + rng.random((300, 3)) * (hi - lo)
    found = containing(m, x)
    assert all(len(f) == 1 for f in found)
    np.testing.assert_array_equal(m.locate(x), [f[0] for f in found])


def test_conforming_except_at_hanging_nodes(small):
    """A node on a leaf's boundary that is not one of its corners is a hanging node."""
    m = small
    _, _, ilo, ihi = boxes(m)
    on = np.all((m.ijk[:, :, None] >= ilo[:, None, :]) & (m.ijk[:, :, None] <= ihi[:, None, :]), 0)
    corner = np.zeros_like(on)
    corner[m.t, np.arange(m.n_elements)[None, :]] = True
    extra = np.unique(np.nonzero(on & ~corner)[0])
    assert len(extra) > 100
    np.testing.assert_array_equal(extra, m.hanging)
    assert len(np.intersect1d(m.independent, m.hanging)) == 0
    assert len(m.independent) + len(m.hanging) == m.n_nodes
    # no duplicate nodes
    assert len(np.unique(m.p, axis=1).T) == m.n_nodes


# -- 2. 2:1 balance --------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["small", "graded"])
def test_two_to_one_balance(case, request):
    m = request.getfixturevalue(case)
    _, _, ilo, ihi = boxes(m)
    assert m.level.max() - m.level.min() >= 2
    jumps = []
    for s in range(0, m.n_elements, 512):
        touch = np.all(
            (ilo[:, s : s + 512, None] <= ihi[:, None, :])
            & (ilo[:, None, :] <= ihi[:, s : s + 512, None]),
            axis=0,
        )  # closed boxes intersect: face, edge or vertex neighbours
        i, j = np.nonzero(touch)
        jumps.append(np.abs(m.level[s + i] - m.level[j]))
    jumps = np.concatenate(jumps)
    assert jumps.max() == 1
    assert np.count_nonzero(jumps == 1) > 100


# -- 3. constraints ---------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["small", "graded"])
def test_prolongation_reproduces_linear_fields(case, request):
    m = request.getfixturevalue(case)
    pr = m.prolongation
    assert pr.shape == (m.n_nodes, m.n_independent)
    np.testing.assert_array_equal(np.diff(m.independent) > 0, True)
    ident = pr[m.independent]
    assert (ident != sp.identity(m.n_independent)).nnz == 0
    rows = pr[m.hanging]
    assert set(np.unique(rows.data)) <= {0.25, 0.5}
    assert set(np.unique(rows.getnnz(axis=1))) == {2, 4}  # edge and face hanging nodes
    np.testing.assert_allclose(pr.sum(axis=1).A1, 1.0, rtol=0, atol=1e-15)
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(3, 3)), rng.normal(size=3)
    f = (a @ m.p + b[:, None]).T  # (n_nodes, 3)
    np.testing.assert_allclose(pr @ f[m.independent], f, rtol=0, atol=1e-12)


def face_pairs(m: OctreeMesh, rng):
    """Random points on interior leaf faces and the leaves on both sides."""
    blo, bhi, _, _ = boxes(m)
    pts, inner, outer = [], [], []
    h_min = (bhi - blo).min()
    for axis, side in itertools.product(range(3), (0, 1)):
        x = blo + rng.random((2, *blo.shape)) * (bhi - blo)  # 2 points per face
        x[:, axis] = (bhi if side else blo)[axis]
        x = x.transpose(0, 2, 1).reshape(-1, 3)
        e = np.tile(np.arange(m.n_elements), 2)
        ok = (x[:, axis] > m.lo[axis]) & (x[:, axis] < m.hi[axis])
        step = np.zeros(3)
        step[axis] = (1 if side else -1) * 1e-3 * h_min
        nb = m.locate(x[ok] + step)
        pts.append(x[ok])
        inner.append(e[ok])
        outer.append(nb)
    return np.concatenate(pts), np.concatenate(inner), np.concatenate(outer)


def test_constrained_field_is_continuous(small):
    m = small
    rng = np.random.default_rng(1)
    x, e1, e2 = face_pairs(m, rng)
    # the located neighbour really lies across the face (brute-force check of a sample)
    for i in rng.choice(len(x), 50, replace=False):
        assert e2[i] in containing(m, x[i : i + 1])[0] and e2[i] != e1[i]
    coarse_fine = m.level[e1] != m.level[e2]
    assert coarse_fine.sum() > 200
    u = rng.normal(size=m.n_independent)
    v = m.prolongation @ u
    jump = trilinear(m, e1, x, v) - trilinear(m, e2, x, v)
    assert abs(jump).max() < 1e-12
    # the check is sensitive: unconstrained hanging values give O(1) jumps
    w = v.copy()
    w[m.hanging] = rng.normal(size=len(m.hanging))
    jump = trilinear(m, e1, x, w) - trilinear(m, e2, x, w)
    assert abs(jump[coarse_fine]).max() > 0.1
    assert abs(jump[~coarse_fine]).max() < 1e-12  # conforming faces stay continuous


# -- 4. elastic patch test ----------------------------------------------------------------


def test_elastic_patch_test(small):
    m = small
    mu, kappa = 2.332, 100.0
    k = fem.assemble_stiffness(m.p, m.t, mu, kappa)
    pp = m.dof_prolongation()
    assert (pp - sp.kron(m.prolongation, sp.identity(3))).nnz == 0
    kr = sp.csr_matrix(pp.T @ k @ pp)
    xi = m.p[:, m.independent]
    bnd = np.any((xi == m.lo[:, None]) | (xi == m.hi[:, None]), axis=0)
    assert 0 < bnd.sum() < len(bnd)
    fixed = np.repeat(bnd, 3)
    rng = np.random.default_rng(4)
    grad, shift = 0.05 * rng.normal(size=(3, 3)), rng.normal(size=3)
    exact = (grad @ xi + shift[:, None]).T.ravel()  # DOF 3 node + comp
    u = np.zeros(kr.shape[0])
    u[fixed] = exact[fixed]
    free = ~fixed
    rhs = -kr[free][:, fixed] @ u[fixed]
    u[free] = spla.spsolve(sp.csc_matrix(kr[free][:, free]), rhs)
    assert abs(u - exact).max() < 1e-9 * abs(exact).max()
    # and the full field (hanging nodes included) is the linear field
    full = (pp @ u).reshape(-1, 3)
    np.testing.assert_allclose(full, (grad @ m.p + shift[:, None]).T, rtol=0, atol=1e-9)
    # sensitivity: dropping the constraints (hanging nodes as free nodes of the
    # nonconforming mesh) breaks the patch test
    bnd_all = np.any((m.p == m.lo[:, None]) | (m.p == m.hi[:, None]), axis=0)
    fx = np.repeat(bnd_all, 3)
    ex_all = (grad @ m.p + shift[:, None]).T.ravel()
    un = ex_all.copy()
    un[~fx] = spla.spsolve(sp.csc_matrix(k[~fx][:, ~fx]), -k[~fx][:, fx] @ ex_all[fx])
    assert abs(un - ex_all).max() > 1e-4 * abs(ex_all).max()


# -- 5. refinement rule ---------------------------------------------------------------------


def ellipse_points(c, angles, n_r=6, n_t=24):
    """Points filling each ellipse (boundary included), (n · n_r · n_t + n, 2)."""
    r, t = np.meshgrid(np.linspace(0, 1, n_r + 1)[1:], np.linspace(0, 2 * np.pi, n_t))
    a, b = SEMI
    pts = [c]
    for (cx, cy), ang in zip(c, angles, strict=True):
        lx, ly = a * r * np.cos(t), b * r * np.sin(t)
        pts.append(
            np.stack(
                [
                    cx + lx * np.cos(ang) - ly * np.sin(ang),
                    cy + lx * np.sin(ang) + ly * np.cos(ang),
                ],
                axis=-1,
            ).reshape(-1, 2)
        )
    return np.concatenate(pts)


def box_distance(blo, bhi, pts):
    """Distance from each box to the nearest of pts (on the top surface z = 0)."""
    best = np.full(blo.shape[1], np.inf)
    for s in range(0, len(pts), 256):
        q = np.column_stack([pts[s : s + 256], np.zeros(len(pts[s : s + 256]))])
        gap = np.maximum(blo[:, :, None] - q.T[:, None], q.T[:, None] - bhi[:, :, None])
        gap = np.maximum(gap, 0.0)
        best = np.minimum(best, np.sqrt((gap**2).sum(axis=0)).min(axis=1))
    return best


@pytest.mark.parametrize("case,g", [("small", 2.0), ("graded", 2.0), ("graded", 1.0)])
def test_refinement_rule(case, g, request):
    args = SMALL if case == "small" else GRADED
    m = request.getfixturevalue(case) if g == 2.0 else octree_block(**args, growth_distance=g)
    blo, bhi, _, _ = boxes(m)
    edge = (bhi - blo).max(axis=0)
    pts = ellipse_points(np.asarray(args["centres"]), args["angles"])
    # every leaf touching a patch is of the finest level, edge <= h
    touching = np.unique(np.concatenate(containing(m, np.column_stack([pts, np.zeros(len(pts))]))))
    assert len(touching) >= 8
    assert np.all(m.level[touching] == m.depth) and edge[touching].max() <= args["h"]
    # every leaf satisfies E <= max(h, dist / g) (dist: to sampled patch points >= exact)
    d = box_distance(blo, bhi, pts)
    assert np.all(edge <= np.maximum(args["h"], d / g) * (1 + 1e-12))
    # graded: the mean edge grows with the distance
    bands = [0.0, 1.0, 3.0, 8.0, 20.0, np.inf]
    bins = [(d >= lo) & (d < hi) for lo, hi in itertools.pairwise(bands)]
    means = [edge[b].mean() for b in bins if b.any()]
    assert len(means) >= 4 and np.all(np.diff(means) > 0), means


def test_growth_distance_controls_the_fine_region(graded):
    m1 = octree_block(**GRADED, growth_distance=1.0)
    m3 = octree_block(**GRADED, growth_distance=3.0)
    n = [np.count_nonzero(m.level == m.depth) for m in (m1, graded, m3)]
    assert n[0] < n[1] < n[2]
    # far fewer elements than the uniform finest mesh (400 × 400 × 40)
    assert m3.n_elements < 2e-3 * 400 * 400 * 40


def test_coarse_far_away_and_deterministic(graded):
    m = graded
    e = m.locate([[-95.0, -95.0, -19.0], [90.0, -60.0, -1.0]])
    assert m.level[e].tolist() == [0, 0]
    assert np.all((m.p[:, m.t[7, e]] - m.p[:, m.t[0, e]]) == 20.0)
    again = octree_block(**GRADED)
    for name in ("p", "t", "independent", "level", "ijk"):
        np.testing.assert_array_equal(getattr(again, name), getattr(m, name))
    for name in ("data", "indices", "indptr"):
        np.testing.assert_array_equal(
            getattr(again.prolongation, name), getattr(m.prolongation, name)
        )


def test_default_roots_and_depth():
    m = octree_block(
        (-500, -500, -100), (500, 500, 0), [[0.0, 0.0]], SEMI, [0.0], 0.5, growth_distance=1.0
    )
    assert m.roots == (10, 10, 1) and m.depth == 8  # 100 µm / 2**8 = 0.39 µm <= 0.5
    m = octree_block((0, 0, 0), (30, 20, 10), [[5.0, 5.0]], SEMI, [0.0], 2.0, roots=(1, 1, 1))
    assert m.roots == (1, 1, 1) and m.depth == 4  # 30 / 16 <= 2 < 30 / 8
    m = octree_block((0, 0, 0), (30, 20, 10), np.zeros((0, 2)), SEMI, [], 2.0)
    assert m.n_elements == 6 and m.n_independent == m.n_nodes == 24  # roots only


# -- 6. surface interpolation ---------------------------------------------------------------


def test_surface_interpolation(graded):
    m = graded
    rng = np.random.default_rng(5)
    xy = np.vstack(
        [
            rng.uniform(-100, 100, (200, 2)),
            rng.uniform(-4, 5, (200, 2)),
            [[100.0, 100.0], [-100.0, 0.0], [3.0, -2.5]],
        ]
    )
    w = m.surface_interpolation(xy)
    assert w.shape == (len(xy), m.n_nodes)
    np.testing.assert_allclose(w.sum(axis=1).A1, 1.0, rtol=0, atol=1e-14)
    assert w.getnnz(axis=1).max() <= 4
    assert np.all(np.isin(w.indices, m.top_nodes()))
    a, b = rng.normal(size=(3, 3)), rng.normal(size=3)
    f = (a @ m.p + b[:, None]).T
    x3 = np.column_stack([xy, np.zeros(len(xy))])
    np.testing.assert_allclose(w @ f, x3 @ a.T + b, rtol=0, atol=1e-12)
    # a constrained random field: the value of the leaf containing the point
    v = m.prolongation @ rng.normal(size=m.n_independent)
    for i in rng.choice(len(xy), 30, replace=False):
        for e in containing(m, x3[i : i + 1])[0]:  # every leaf on it agrees
            ref = trilinear(m, np.array([e]), x3[i : i + 1], v)[0]
            assert (w[i] @ v)[0] == pytest.approx(ref, abs=1e-12)
    assert np.all(m.p[2, m.top_nodes()] == 0.0)
    assert len(m.top_nodes()) == np.count_nonzero(m.ijk[2] == m.ijk[2].max())


def test_surface_interpolation_errors(small):
    msg = r"point 1 at \[10.5, 0.0\] is outside the top surface \[-10, 10\] × \[-10, 10\] µm"
    with pytest.raises(GeometryError, match=msg):
        small.surface_interpolation([[0.0, 0.0], [10.5, 0.0], [-11.0, 0.0]])
    with pytest.raises(ParameterError, match=r"shape \(3,\); expected \(m, 2\)"):
        small.surface_interpolation([0.0, 0.0, 0.0])
    with pytest.raises(ParameterError, match="not finite"):
        small.surface_interpolation([[np.nan, 0.0]])
    with pytest.raises(GeometryError, match=r"point 0 at \[0.0, 0.0, 0.5\] is outside the block"):
        small.locate([[0.0, 0.0, 0.5]])


# -- 7. bad input ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "change,error,message",
    [
        (dict(h=0.0), ParameterError, r"h = 0.0 must be a finite number > 0"),
        (dict(h=-1.0), ParameterError, r"h = -1.0 must be a finite number > 0"),
        (dict(h=float("nan")), ParameterError, r"h = nan"),
        (dict(h="fine"), ParameterError, r"h = 'fine' must be a number"),
        (dict(lo=(-10, 10, -10)), GeometryError, r"empty along y: lo\[1\] = 10 >= hi\[1\] = 10"),
        (dict(hi=(10, 10, -12)), GeometryError, r"empty along z: lo\[2\] = -10 >= hi\[2\] = -12"),
        (dict(lo=(0, 0)), ParameterError, r"lo has shape \(2,\); expected \(3,\)"),
        (dict(centres=[[0, 0], [0, -11]]), GeometryError, r"target 1 at \[0.0, -11.0\] is out"),
        (dict(centres=[0.0, 0.0]), ParameterError, r"centres has shape \(2,\); expected \(n, 2\)"),
        (dict(centres=[[0, 0, 0], [1, 1, 1]]), ParameterError, r"centres has shape \(2, 3\)"),
        (dict(angles=[0.0]), ParameterError, r"angles has shape \(1,\); expected \(2,\)"),
        (dict(angles=[0.0, np.inf]), ParameterError, r"angles\[1\] = inf is not finite"),
        (dict(semi_axes=(0.5, 1.0)), ParameterError, r"major semi-axis"),
        (dict(semi_axes=(1.0, 0.0)), ParameterError, r"semi_axes\[1\] \(minor semi-axis\) = 0.0"),
        (dict(semi_axes=1.0), ParameterError, r"semi_axes = 1.0 must be two lengths"),
        (dict(growth_distance=0), ParameterError, r"growth_distance = 0 must be"),
        (dict(depth_weight=-1), ParameterError, r"depth_weight = -1 must be a finite number >= 0"),
        (dict(roots=(2, 2)), ParameterError, r"roots = \(2, 2\) must be three integers >= 1"),
        (dict(roots=(2, 0, 1)), ParameterError, r"roots = \(2, 0, 1\)"),
        (dict(roots=(2.0, 2.0, 1.0)), ParameterError, r"three integers"),
        (dict(max_elements=100), ParameterError, r"exceeds max_elements = 100"),
        (dict(h=1e-12), ParameterError, r"h = 1e-12 µm is too small"),
    ],
)
def test_bad_input(change, error, message):
    with pytest.raises(error, match=message):
        octree_block(**{**SMALL, **change})
