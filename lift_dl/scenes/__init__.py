"""One entry point per scene (``lift run``): a scene declares its stages in
``configs/scene/*.yaml``; only the stages that are on run (:mod:`.stages`), and every run
records what ran in ``DIR/run.json`` (:mod:`.run`)."""
from .run import compose, detect_scene, inspect_input, plan, prepare, run_scene, scene_names
from .stages import STAGES, Context

__all__ = ["STAGES", "Context", "compose", "detect_scene", "inspect_input", "plan", "prepare", "run_scene",
           "scene_names"]
