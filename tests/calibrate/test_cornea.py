"""The pupil through the generic cornea (calibrate.cornea) against the simulated lab's ray-traced eye."""

import numpy as np

from calibrate import cornea


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_the_camera_ray_to_the_pupil_is_the_one_the_ray_traced_eye_shows():
    """The simulated eye (the population-mean eye, no kappa) imaged by its eye camera: the ray through the apparent
    pupil centre (the refracted outline's ellipse centre) is the ray that reaches the pupil's centre through the
    cornea, within what the ellipse centre and the point image differ by; a fixed apparent pupil is further off."""
    from drivers.sim.eye_camera import HeadsetGeometry, pupil_direction_cam
    from drivers.sim.eyes import EyeModel, eye_centres_head
    from drivers.sim.hmgt import direction_head

    eye, geometry = EyeModel(kappa_left_deg=(0.0, 0.0)), HeadsetGeometry()
    T = geometry.T_head_eye_cam("left")
    c, X = T[:3, 3], eye_centres_head(eye)[0]
    axes = np.array([direction_head(y, p) for y in (-25, 0, 25) for p in (-25, 0, 20)])
    seen = np.array([T[:3, :3] @ pupil_direction_cam(eye, "left", a, geometry) for a in axes])  # head frame
    model = cornea.camera_rays(c, X, axes)
    fixed = _unit(X + 0.01155 * axes - c)  # the paraxial entrance pupil on its sphere
    off_deg = np.degrees(np.arccos(np.clip(np.sum(model * seen, axis=1), -1, 1)))
    fixed_deg = np.degrees(np.arccos(np.clip(np.sum(fixed * seen, axis=1), -1, 1)))
    # 0.01-0.06 deg of camera ray (0.02-0.5 for the fixed pupil): the ellipse's centre is not the point image
    assert off_deg.max() < 0.08 and off_deg.mean() < 0.3 * fixed_deg.mean()
    # and back: the optical axes that show those rays, from a start 3 deg off
    start = _unit(axes + 0.05 * np.array([1.0, -1.0, 0.0]))
    np.testing.assert_allclose(cornea.optical_axes(c, model, X, start), axes, atol=1e-8)


def test_the_recalibrations_spline_of_the_refracting_shift_follows_the_cornea():
    """EyeShift(refracting=True) evaluates a spline made once a shift (calibrate.hmgt._refraction_map): over seed-3's
    range it gives the cornea's own rays, and the rays differ from the fixed-pupil model's by what refraction adds."""
    from acquire.frames import invert_transform, transform_points
    from calibrate import hmgt
    from drivers.sim.eye_camera import HeadsetGeometry
    from drivers.sim.eyes import EyeModel, eye_centres_head

    geometry = HeadsetGeometry()
    T_scene_head = invert_transform(geometry.T_head_scene_cam)
    E = transform_points(T_scene_head, eye_centres_head(EyeModel())[0])
    c = (T_scene_head @ geometry.T_head_eye_cam("left"))[:3, 3]
    tau = np.array([0.002, -0.0015, 0.003])
    yaw, pitch = np.meshgrid(*[np.radians(np.arange(-30.0, 31.0, 5.0))] * 2)
    o = np.column_stack([np.cos(pitch.ravel()) * np.sin(yaw.ravel()), np.sin(pitch.ravel()),
                         np.cos(pitch.ravel()) * np.cos(yaw.ravel())])
    now = cornea.camera_rays(c, E + tau, o)
    shift = hmgt.EyeShift(tau, c, refracting=True)
    exact, spline = shift.unshifted(now, E, exact=True), shift.unshifted(now, E)
    # the same eye poses at E, to what the solves converge to at the range's edge (~1e-5, 0.0005 deg)
    np.testing.assert_allclose(exact, cornea.camera_rays(c, E, o), atol=5e-5)

    def deg(a, b):
        return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)))

    assert np.median(deg(spline, exact)) < 1e-4 and deg(spline, exact).max() < 0.01
    assert np.median(deg(hmgt.EyeShift(tau, c).unshifted(now, E), exact)) > 0.02
