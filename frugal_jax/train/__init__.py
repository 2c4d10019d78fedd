"""Training: the state pytree and jitted step, schedules, ray tables, the shared loop."""

from .loop import Interrupted as Interrupted, fit as fit
from .rays import camera_rays as camera_rays, ray_table as ray_table, view_rays as view_rays
from .state import TrainState as TrainState, init_state as init_state, make_train_step as make_train_step

__all__ = ["Interrupted", "TrainState", "camera_rays", "fit", "init_state", "make_train_step", "ray_table",
           "view_rays"]
