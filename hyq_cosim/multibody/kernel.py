"""ctypes binding of the native contact/readout kernel (``native/hyq_kernel.c``), built on first use."""
from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from fmus.cbuild import build_shared_library

from hyq_cosim.robot.description import QuadrupedDescription
from hyq_cosim.multibody.terrain import HeightField

_SOURCE = Path(__file__).parent / "native" / "hyq_kernel.c"
_P = ctypes.POINTER(ctypes.c_double)

# Offsets into the readout buffer written by hyq_kernel_readout (see the C source).
READOUT_LAYOUT = {
    "kinetic_energy": (0, ()), "potential_energy": (1, ()), "com": (2, (3,)), "com_velocity": (5, (3,)),
    "angular_velocity_world": (8, (3,)), "base_rotation": (11, (3, 3)), "base_quaternion": (20, (4,)),
    "linear_velocity_base": (24, (3,)), "angular_velocity_base": (27, (3,)),
    "foot_positions_world": (30, (4, 3)), "foot_positions_base": (42, (4, 3)),
    "foot_velocities_world": (54, (4, 3)), "contact_forces": (66, (4, 3)), "contact_points": (78, (4, 3)),
    "in_contact": (90, (4,)), "centre_of_pressure": (94, (3,)), "total_normal_force": (97, ()),
    "q": (98, (18,)), "qd": (116, (18,)),
}
READOUT_SIZE = 134


def _lib() -> ctypes.CDLL:
    global _LIB
    try:
        return _LIB
    except NameError:
        pass
    lib = ctypes.CDLL(str(build_shared_library("hyq_kernel", [_SOURCE])))
    lib.hyq_kernel_param_count.restype = ctypes.c_int
    lib.hyq_kernel_create.restype = ctypes.c_void_p
    lib.hyq_kernel_create.argtypes = [_P, ctypes.c_int, _P, ctypes.c_int, ctypes.c_int]
    lib.hyq_kernel_free.argtypes = [ctypes.c_void_p]
    lib.hyq_kernel_reset_contacts.argtypes = [ctypes.c_void_p]
    lib.hyq_kernel_forces.restype = ctypes.c_int
    lib.hyq_kernel_forces.argtypes = [ctypes.c_void_p, _P, _P, _P, _P, ctypes.c_int, _P, _P, _P, _P, _P]
    lib.hyq_kernel_readout.restype = ctypes.c_int
    lib.hyq_kernel_readout.argtypes = [ctypes.c_void_p, _P, _P, _P]
    lib.hyq_kernel_step.restype = ctypes.c_int
    lib.hyq_kernel_step.argtypes = [ctypes.c_void_p, _P, _P, _P, _P]
    lib.hyq_kernel_mass_matrix.restype = ctypes.c_int
    lib.hyq_kernel_mass_matrix.argtypes = [ctypes.c_void_p, _P, _P]
    lib.hyq_kernel_point_mobility.restype = ctypes.c_int
    lib.hyq_kernel_point_mobility.argtypes = [ctypes.c_void_p, _P, ctypes.c_int, _P, _P]
    _LIB = lib
    return lib


def ptr(a: np.ndarray):
    """ctypes pointer to a C-contiguous float64 array (take it once, outside hot loops)."""
    assert a.dtype == np.float64 and a.flags.c_contiguous
    return a.ctypes.data_as(_P)


class ContactKernel:
    """Owns one native kernel instance: robot geometry and inertia, contact law, stops, terrain.

    ``step_size`` is the multibody step the kernel is called at; with ``implicit`` the contact force of a
    step is the linearly implicit one over that step (see native/hyq_kernel.c), else the law's value at
    the step's start.
    """

    def __init__(self, robot: QuadrupedDescription, terrain: HeightField, *, gravity: float,
                 contact_stiffness: float, contact_damping: float, tangential_stiffness: float,
                 tangential_damping: float, friction: float, stop_stiffness: float, stop_damping: float,
                 step_size: float, implicit: bool = True):
        lib = _lib()
        p: list[float] = []
        for leg in robot.legs:
            for j in leg.joints:
                p += list(j.origin_rotation.ravel()) + list(j.origin_xyz) + list(j.axis)
        bodies = [robot.trunk] + [link for leg in robot.legs for link in leg.links]
        for body in bodies:
            p += [body.inertial.mass] + list(body.inertial.com) + list(body.inertial.inertia.ravel())
        for leg in robot.legs:
            p += list(leg.foot_offset)
        p += [robot.legs[0].foot_radius, gravity, contact_stiffness, contact_damping,
              tangential_stiffness, tangential_damping, friction]
        p += list(robot.joint_lower) + list(robot.joint_upper) + [stop_stiffness, stop_damping]
        p += [terrain.x0, terrain.y0, terrain.dx, terrain.dy]
        p += [step_size, 1.0 if implicit else 0.0]
        params = np.array(p, dtype=np.float64)
        if params.size != lib.hyq_kernel_param_count():
            raise RuntimeError(f"kernel parameter layout mismatch: {params.size} vs {lib.hyq_kernel_param_count()}")
        H = np.ascontiguousarray(terrain.heights, dtype=np.float64)
        nx, ny = (H.shape if H.size else (0, 0))
        self._lib = lib
        self._handle = lib.hyq_kernel_create(ptr(params), params.size, ptr(H.reshape(-1) if H.size else np.zeros(1)),
                                             nx, ny)
        if not self._handle:
            raise MemoryError("hyq_kernel_create failed")
        self.forces = lib.hyq_kernel_forces
        self.readout = lib.hyq_kernel_readout
        self.step = lib.hyq_kernel_step

    @property
    def handle(self) -> int:
        return self._handle

    def reset_contacts(self) -> None:
        """Forget the contact state (anchors, previous step): the next step starts afresh."""
        self._lib.hyq_kernel_reset_contacts(self._handle)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """The tree's 18x18 mass matrix at ``q`` from the kernel's own inertias (what the contact uses)."""
        q = np.ascontiguousarray(q, dtype=np.float64)
        M = np.zeros((18, 18))
        if not self._lib.hyq_kernel_mass_matrix(self._handle, ptr(q), ptr(M)):
            raise ValueError("mass matrix is singular at this q")
        return M

    def point_mobility(self, q: np.ndarray, leg: int, point: np.ndarray) -> np.ndarray:
        """J M^-1 J^T (3x3) of a world ``point`` moving with leg ``leg``'s lower leg, at ``q``."""
        q = np.ascontiguousarray(q, dtype=np.float64)
        x = np.ascontiguousarray(point, dtype=np.float64)
        out = np.zeros((3, 3))
        if not self._lib.hyq_kernel_point_mobility(self._handle, ptr(q), int(leg), ptr(x), ptr(out)):
            raise ValueError(f"leg = {leg} must be 0..3 and the mass matrix regular")
        return out

    def __del__(self):
        if getattr(self, "_handle", None):
            self._lib.hyq_kernel_free(self._handle)
            self._handle = None
