"""Non-line-of-sight imaging through LIFT (Supplementary Note 6): transient rendering of
hidden scenes, LIFT measurement and per-time-bin reconstruction of the wall cube, the
unwarp of the camera-to-wall path, and phasor-field reconstruction (time-domain
backprojection and fast Rayleigh-Sommerfeld diffraction). The wall-cube reconstruction
(:func:`lift_dl.nlos.wallcube.reconstruct_wall`) is imported from its module: it runs the
reconstruction backends, which this package (imported by the data sources) does not load."""
from .phasor import C, METHODS, PhasorSetup, VolumeGrid, backprojection, phasor_kernel, reconstruct_lattice, rsd
from .render import Scene, WallSetup, make_scene, render_transient, voxelize
from .wall import frames_to_wall, measure, nlos_geometry, unwarp, wall_to_frames

__all__ = ["C", "METHODS", "PhasorSetup", "VolumeGrid", "backprojection", "phasor_kernel", "reconstruct_lattice",
           "rsd", "Scene", "WallSetup", "make_scene", "render_transient", "voxelize", "frames_to_wall",
           "measure", "nlos_geometry", "unwarp", "wall_to_frames"]
