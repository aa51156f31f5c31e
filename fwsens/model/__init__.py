"""Layer 1, the model: :class:`Model` and :func:`load_model`, the build and cache of a user's model file
(:mod:`fwsens.model.build`), and the inputs (:mod:`fwsens.model.inputs`, public as :mod:`fwsens.maneuvers`).

It imports only the base modules (errors, units, validation, display) and the compiled seam ``fwsens._core``.
"""

from fwsens.model.core import (
    GENERATOR_VERSION,
    Model,
    ParamsLike,
    Quantity,
    available_models,
    load_model,
    load_study_data,
    model_dirs,
    speed_range,
    user_models,
)

__all__ = ["GENERATOR_VERSION", "Model", "ParamsLike", "Quantity", "available_models", "load_model",
           "load_study_data", "model_dirs", "speed_range", "user_models"]
