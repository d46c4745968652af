"""The truth of a contact from the signed distance over the face (palpate.systems.pad_model):
known answers on planes, ridges and a drop (issue 32 item 1)."""

import numpy as np

from palpate.models.tactile_module import PAD_SIZE, TILT_LIMIT
from palpate.systems.pad_model import face_truth, truth_classes

H = 0.5 * PAD_SIZE[0]


def _truth(height, z_face, R=np.eye(3), tilt=0.0):
    t = face_truth(np.array([[0.15, 0.0, z_face]]), R[None], height)
    return t, truth_classes(t, [tilt], tilt_limit_rad=TILT_LIMIT)[0]


def test_flat_face_pressed_on_a_plane_is_one_patch_at_its_centre():
    t, cls = _truth(lambda x, y: np.full(np.shape(x), 0.02), 0.02 - 5e-5)
    assert t["patches"][0] == 1 and t["touch_fraction"][0] == 1.0
    assert t["over_fraction"][0] == 1.0 and abs(t["touch_u_m"][0]) < 1e-9
    assert np.isclose(t["centre_gap_m"][0], -5e-5) and cls == "ok"


def test_face_on_two_ridges_is_bridged():
    # Two 1 mm-wide ridges 16 mm apart, 2 mm high: the face rests on both, its centre 2 mm up.
    def ridges(x, y):
        return 0.02 + 2e-3 * (np.abs(np.abs(np.asarray(x) - 0.15) - 8e-3) < 0.6e-3)

    t, cls = _truth(ridges, 0.022 - 5e-5)
    assert t["patches"][0] == 2 and np.isclose(t["centre_gap_m"][0], 2e-3 - 5e-5)
    assert cls == "bridged"


def test_face_half_over_a_drop_and_face_on_its_stop_are_edge():
    def box(x, y):
        return np.where(np.asarray(x) < 0.15 + 2e-3, 0.03, 0.0)   # a box top ending 2 mm past

    t, cls = _truth(box, 0.03 - 5e-5)
    # The lattice's columns past the edge (u > 2 mm) are over the table 30 mm below.
    assert 0.3 < t["over_fraction"][0] < 0.7 and cls == "edge"
    _, cls = _truth(lambda x, y: np.full(np.shape(x), 0.02), 0.02 - 5e-5, tilt=TILT_LIMIT)
    assert cls == "edge"


def test_lifted_face_touches_nothing():
    t, cls = _truth(lambda x, y: np.full(np.shape(x), 0.02), 0.021)
    assert t["patches"][0] == 0 and cls == "none"
