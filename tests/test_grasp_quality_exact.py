"""Grasp quality against answers derived on paper: each test can fail a wrong implementation.

- force closure where only one contact is inside its friction cone (a test that only compares
  the two normals, within 2·atan(mu) of antiparallel, calls these closed);
- robust force closure on a sphere and on wedges against closed-form probabilities (RFC with
  the wrong noise, e.g. doubled, is many standard errors off);
- Ferrari-Canny epsilon of a box grasp against its closed form, away from the origin and in
  two length units (torques about the origin, or unscaled, give other values).
Monte Carlo tolerances are 4 binomial standard errors of the expected probability.
"""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy import integrate, stats
from scipy.spatial.transform import Rotation

from deformgrasp.geometry.antipodal import sample_antipodal
from deformgrasp.geometry.grasp_quality import (
    Sigmas,
    ferrari_canny,
    force_closure,
    robust_force_closure,
)
from deformgrasp.geometry.raycast import JAW_MARGIN, RayCaster, contacts_along_axis

MU = 0.5
MAX_WIDTH = 0.05


def prism(left_tilt_deg: float, right_tilt_deg: float, height=0.03, bottom=0.02, depth=0.04):
    """A convex prism along y whose left and right faces lean out of the vertical by the given
    angles (degrees): a horizontal closing line meets each at that angle to its normal."""
    tl, tr = np.tan(np.deg2rad([left_tilt_deg, right_tilt_deg])) * height
    xz = [(-bottom / 2, 0), (bottom / 2, 0), (bottom / 2 + tr, height), (-bottom / 2 - tl, height)]
    pts = [(x, y, z) for x, z in xz for y in (-depth / 2, depth / 2)]
    m = trimesh.convex.convex_hull(np.array(pts, float))
    # the closing line (the x axis) crosses both slanted faces at mid-height, centred between them
    m.apply_translation([-(tr - tl) / 4, 0, -height / 2])
    return m


def close_along_x(mesh):
    caster = RayCaster(mesh.vertices, mesh.faces)
    ok, ca, cb, na, nb, _ = contacts_along_axis(caster, np.zeros((1, 3)), np.array([[1.0, 0, 0]]),
                                                MAX_WIDTH)
    assert ok[0]
    return caster, ca, cb, na, nb


def binomial_tolerance(p: float, n: int) -> float:
    return 4.0 * np.sqrt(p * (1.0 - p) / n)


# --- force closure: both contacts, each in its own cone --------------------------------------

@pytest.mark.parametrize("left,right,closed", [
    (0.0, 20.0, True),    # right face inside its cone (atan 0.5 = 26.57 deg)
    (0.0, 35.0, False),   # only the left contact is inside: normals 35 deg < 2 atan(mu) apart
    (35.0, 0.0, False),   # the same, with jaw a on the bad face
    (0.0, 50.0, False),
    (20.0, 20.0, True),
    (-15.0, 35.0, False),  # normals 20 deg apart, the right one outside its cone
])
def test_force_closure_needs_each_contact_inside_its_own_cone(left, right, closed):
    *_, ca, cb, na, nb = close_along_x(prism(left, right))
    np.testing.assert_allclose(np.rad2deg(np.arccos(-na[0, 0])), abs(left), atol=1e-4)
    assert bool(force_closure(ca, cb, na, nb, MU)[0]) is closed


def test_antiparallel_normals_with_the_contact_line_outside_both_cones_are_not_closed():
    """Parallel faces, contacts offset along them: the normals are exactly antiparallel, but the
    line between the contacts makes atan(offset / width) with both."""
    ca, na, nb = np.zeros((3, 3)), np.tile([-1.0, 0, 0], (3, 1)), np.tile([1.0, 0, 0], (3, 1))
    offset = 0.03 * np.array([0.4, 0.45, 0.6])  # atan: 21.8, 24.2, 31.0 degrees; cone 26.57
    cb = np.stack([np.full(3, 0.03), offset, np.zeros(3)], axis=1)
    assert force_closure(ca, cb, na, nb, MU).tolist() == [True, True, False]
    assert force_closure(ca, cb, na, nb, 0.61).tolist() == [True, True, True]


def test_force_closure_is_symmetric_in_the_jaws_and_exact_at_the_cone_edge():
    rng = np.random.default_rng(0)
    n = 2000
    ca, line = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    line /= np.linalg.norm(line, axis=1, keepdims=True)
    cb = ca + 0.03 * line
    # inward normal of jaw a at angle ta from the line, of jaw b at tb from the reverse line
    ta, tb = rng.uniform(0, np.deg2rad(60), n), rng.uniform(0, np.deg2rad(60), n)
    perp = np.cross(line, rng.normal(size=(n, 3)))
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    other = np.cross(line, perp)
    inward_a = np.cos(ta)[:, None] * line + np.sin(ta)[:, None] * perp
    inward_b = -np.cos(tb)[:, None] * line + np.sin(tb)[:, None] * other
    want = (ta <= np.arctan(MU)) & (tb <= np.arctan(MU))
    assert 0.1 < want.mean() < 0.3 and (want != (ta <= np.arctan(MU))).sum() > 300
    np.testing.assert_array_equal(force_closure(ca, cb, -inward_a, -inward_b, MU), want)
    np.testing.assert_array_equal(force_closure(cb, ca, -inward_b, -inward_a, MU), want)


# --- robust force closure against closed forms ------------------------------------------------

@pytest.mark.parametrize("tilts", [(23.0, 23.0), (0.0, 31.0)], ids=["symmetric", "one-sided"])
def test_friction_only_rfc_on_a_wedge_is_a_normal_cdf(tilts):
    """With every pose sigma zero, each sample closes on the same contacts, whose worst cone
    angle is alpha (a symmetric wedge of half-angle alpha, or one vertical face and one at
    alpha). Force closure <=> tan(alpha) <= mu_s, mu_s = mu + sigma_mu z, so
    RFC = P(z >= (tan alpha - mu) / sigma_mu) = Phi((mu - tan alpha) / sigma_mu)."""
    caster, ca, cb, *_ = close_along_x(prism(*tilts))
    center, axis = 0.5 * (ca + cb), np.array([[1.0, 0.0, 0.0]])
    sigma_mu, S = 0.1, 40000
    got = robust_force_closure(caster, center, axis, MU, Sigmas(0, 0, 0, 0, sigma_mu), S,
                               np.random.default_rng(7), MAX_WIDTH)[0]
    want = stats.norm.cdf((MU - np.tan(np.deg2rad(max(tilts)))) / sigma_mu)
    assert abs(got - want) < binomial_tolerance(want, S), (got, want)


def sphere_rfc(radius, offset, along, sigma_t, mu, sigma_mu, max_width):
    """Closed-form RFC of a grasp on a sphere, as a 2-D integral of known densities (below)."""
    half = max_width / 2 + JAW_MARGIN  # where the open jaws start, each side of the centre
    rice = stats.rice(offset / sigma_t, scale=sigma_t)

    def clearance(rho):  # P(both jaws start outside the sphere | rho)
        gap = half - np.sqrt(radius ** 2 - rho ** 2)
        return stats.norm.cdf((gap - along) / sigma_t) - stats.norm.cdf((-gap - along) / sigma_t)

    def given_mu(m):  # P(closure | mu_s = m)
        m = max(m, 0.0)
        return integrate.quad(lambda r: rice.pdf(r) * clearance(r), 0.0,
                              radius * m / np.sqrt(1 + m * m), epsabs=1e-11)[0]

    return integrate.quad(lambda z: stats.norm.pdf(z) * given_mu(mu + sigma_mu * z), -8, 8,
                          epsabs=1e-10)[0]


@pytest.fixture(scope="module")
def sphere_caster():
    # 81,920 faces: the inscribed polyhedron's facets and normals move the answer by ~0.002
    # (measured; 5,120 faces: 0.006), under the 0.006 tolerance
    sphere = trimesh.creation.icosphere(6, radius=0.02)
    return RayCaster(sphere.vertices, sphere.faces)


@pytest.mark.parametrize("sig,offset,along", [
    (Sigmas(0.002, 0.0, 0.003, 0.02, 0.2), 0.006, 0.0),
    (Sigmas(0.003, 0.0, 0.004, 0.05, 0.15), 0.005, 0.002),
], ids=["centred", "off-centre"])
def test_rfc_on_a_sphere_matches_its_closed_form(sphere_caster, sig, offset, along):
    """A sphere of radius R at the object origin, a grasp line at perpendicular distance d0 from
    its centre, the grasp centre `along` the line from the foot of that perpendicular.

    Noise. The object rotation turns the grasp about the object origin, the sphere's centre,
    which leaves the sphere as it is: it cannot matter (it is nonzero here to show that). With
    gripper rotation zero, the perturbed line is the nominal one shifted by t ~ N(0, s^2 I),
    s^2 = s_gripper^2 + s_object^2. Split t into t_par (along the line) and t_perp (2-D): the
    perpendicular distance rho = |d0 + t_perp| is Rice(d0, s); the centre's position along
    the line is u = along + t_par ~ N(along, s^2), independent of rho and of mu_s.

    Contacts. The line meets the sphere at u = ±L, L = sqrt(R^2 - rho^2); both normals make
    angle theta with the line, sin(theta) = rho / R. The jaws start at u ± h, h = max_width/2 +
    margin; both start outside the sphere iff |u| < h - L (else a jaw meets a back face first);
    the width 2L <= 2R <= max_width always fits.

    Closure. tan(theta) <= mu_s <=> rho <= R mu_s / sqrt(1 + mu_s^2), mu_s = max(mu + s_mu z, 0).

    So RFC = E_z[ int_0^{R m/sqrt(1+m^2)} Rice(rho; d0, s) (Phi((h-L-along)/s) -
    Phi((-(h-L)-along)/s)) drho ], m = mu + s_mu z: every factor (offset, clearance, friction)
    moves it by more than the tolerance.
    """
    n, S = 250, 400
    rng = np.random.default_rng(11)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    perp = np.cross(axis, rng.normal(size=3))
    perp /= np.linalg.norm(perp)
    center = offset * perp + along * axis
    got = robust_force_closure(sphere_caster, np.tile(center, (n, 1)), np.tile(axis, (n, 1)), MU,
                               sig, S, np.random.default_rng(3), MAX_WIDTH).mean()
    sigma_t = float(np.hypot(sig.gripper_trans, sig.object_trans))
    want = sphere_rfc(0.02, offset, along, sigma_t, MU, sig.friction, MAX_WIDTH)
    assert 0.3 < want < 0.7
    assert abs(got - want) < binomial_tolerance(want, n * S), (got, want)


# --- Ferrari-Canny epsilon ------------------------------------------------------------------

def box_epsilon(mu, half_width, torque_scaling, finger_radius, n_cone):
    """Closed-form L1 epsilon of a box grasped at the centres of two opposite faces.

    In the frame x = closing axis, centre of mass at the origin, the columns are
    (+-1, mu u_k, 0, rho J u_k) per contact (fx, f_yz, tau_x, tau_yz), u_k the n cone-edge
    directions in the yz plane, J a quarter turn, rho = s a mu (a the half-width, s the torque
    scaling), plus the torsion columns (0, 0, +-g, 0), g = s (2/3) mu r. epsilon is the inradius
    of their hull = 1 / (the largest |d| with support h(d) = max_i d.w_i <= 1). With
    v+- = mu d_f +- rho J^T d_tau, h(d) <= 1 reads: d_x + max_k v+.u_k <= 1,
    -d_x + max_k v-.u_k <= 1, |d_tx| g <= 1; max_k v.u_k >= |v| cos(pi/n), with equality
    between two edges. Maximising |d|^2 = d_x^2 + d_tx^2 + |d_f|^2 + |d_tau|^2 (convex) over
    that polytope puts it at a vertex: (d_x, |v+|, |v-|) = (+-1, 0, 2/cos(pi/n)) or its mirror,
    where |d_f|^2 + |d_tau|^2 = |v|^2 (1/mu^2 + 1/rho^2) / 4, and |d_tx| = 1/g. Hence
    epsilon = 1 / sqrt(1 + (1/mu^2 + 1/rho^2) / cos^2(pi/n) + 1/g^2).
    """
    rho = torque_scaling * half_width * mu
    g = torque_scaling * (2.0 / 3.0) * mu * finger_radius
    return 1.0 / np.sqrt(1.0 + (mu ** -2 + rho ** -2) / np.cos(np.pi / n_cone) ** 2 + g ** -2)


@pytest.mark.parametrize("mu,n_cone,finger_radius", [(0.5, 8, 0.005), (0.5, 8, 0.03),
                                                     (0.3, 4, 0.02), (1.0, 16, 0.01)])
def test_ferrari_canny_of_a_box_equals_its_closed_form_wherever_the_box_is(mu, n_cone,
                                                                          finger_radius):
    box = trimesh.creation.box(extents=(0.04, 0.03, 0.08))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    T[:3, 3] = [0.12, -0.07, 0.3]  # far from the object-frame origin: torques are about the com
    box.apply_transform(T)
    caster = RayCaster(box.vertices, box.faces)
    ok, ca, cb, na, nb, w = contacts_along_axis(caster, T[None, :3, 3], T[None, :3, 0], MAX_WIDTH)
    assert ok[0] and w[0] == pytest.approx(0.04, abs=1e-6)
    s = 1.0 / 0.04  # 1 / median extent, as the stage passes
    got = ferrari_canny(ca, cb, na, nb, mu, torque_scaling=s, finger_radius=finger_radius,
                        n_cone=n_cone, center_of_mass=box.center_mass)[0]
    assert got == pytest.approx(box_epsilon(mu, 0.02, s, finger_radius, n_cone), rel=1e-6)


def test_ferrari_canny_is_the_same_in_metres_and_millimetres():
    """Every wrench column is dimensionless (torques and torsion times 1/length), so scaling
    the object, the finger radius and the torque scaling's length together leaves epsilon as
    it is, grasp by grasp (Dex-Net's pi r^2 mu torsion gives 0.0039 vs 0.20 for the box)."""
    pybullet_data = pytest.importorskip("pybullet_data")
    m = trimesh.load(f"{pybullet_data.getDataPath()}/duck_vhacd.obj", force="mesh")
    m.apply_translation(-m.bounds.mean(axis=0))
    m.apply_scale(0.08 / m.extents.max())
    g, _ = sample_antipodal(RayCaster(m.vertices, m.faces), np.random.default_rng(0), target=60)
    contacts = [g[k] for k in ("contact_a", "contact_b", "normal_a", "normal_b")]
    com, s = np.asarray(m.center_mass), 1.0 / float(np.median(m.extents))
    metres = ferrari_canny(*contacts, MU, torque_scaling=s, finger_radius=0.005,
                           center_of_mass=com)
    k = 1000.0
    mm = ferrari_canny(contacts[0] * k, contacts[1] * k, *contacts[2:], MU, torque_scaling=s / k,
                       finger_radius=0.005 * k, center_of_mass=com * k)
    assert (metres > 0).mean() > 0.5
    np.testing.assert_allclose(mm, metres, rtol=1e-7, atol=1e-12)
