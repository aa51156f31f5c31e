"""Vehicle parameters from CommonRoad's vehicle models as fwsens design variables.

CommonRoad's vehicle models (PyPI ``commonroad-vehicle-models``, imported as
``vehiclemodels``; the optional extra ``commonroad``: a missing one is one line naming the pip command)
publish parameter sets of three cars: vehicle 1 (Ford Escort), 2 (BMW 320i)
and 3 (VW Vanagon), from ``vehiclemodels.parameters_vehicleN()``. Their
single-track model ``vehiclemodels.vehicle_dynamics_st.vehicle_dynamics_st``
is, at constant speed and without longitudinal acceleration, the linear model
``bicycle_fws`` once the parameters are mapped as :func:`from_commonroad` does
(``tests/app/io/test_commonroad.py`` integrates both and compares them).

The mapping, with CommonRoad's names as ``vehicle_dynamics_st`` reads them::

    m  = m                                  vehicle mass [kg]
    I  = I_z                                yaw inertia (CommonRoad: of the sprung mass) [kg m^2]
    lf = a,  lr = b                         c.g. (of the sprung mass) to front / rear axle [m]
    Kf = mu C_Sf m g lr / (2 L)             one front tyre [N/rad], L = lf + lr
    Kr = mu C_Sr m g lf / (2 L)             one rear tyre [N/rad]

CommonRoad's axle force is ``mu C_S F_z alpha`` with the static axle load
``F_z`` (``m g lr / L`` in front, ``m g lf / L`` at the rear) and ``C_S`` in
1/rad (cornering stiffness per unit load); fwsens's ``Kf``, ``Kr`` are one tyre
of an axle of two, hence the 2. ``vehicle_dynamics_st`` takes ``mu = tire.p_dy1``,
``C_Sf = C_Sr = -tire.p_ky1 / tire.p_dy1`` (so ``mu C_S = -tire.p_ky1``, one
tyre data set shared by all vehicles) and ``g = 9.81`` m/s^2; :data:`G` is that
value, not standard gravity, so that the models agree.

Because ``C_Sf = C_Sr``, ``Kf lf = Kr lr``: every CommonRoad vehicle is exactly
neutral steer in this model (understeer gradient zero up to rounding).
"""

from __future__ import annotations

import importlib
import math
from importlib import metadata
from typing import Any

import tomli_w

from fwsens._resources import require_extra

#: Gravity [m/s^2] as CommonRoad's ``vehicle_dynamics_st`` sets it (``g = 9.81``).
G = 9.81

#: The CommonRoad vehicles with a single-track parameter set: id -> (short name, car).
VEHICLES: dict[int, tuple[str, str]] = {
    1: ("ford-escort", "Ford Escort"),
    2: ("bmw-320i", "BMW 320i"),
    3: ("vw-vanagon", "VW Vanagon"),
}

#: The publication CommonRoad's parameter files cite for the parameter sets (Tab. 6).
PUBLICATION = 'M. Althoff and G. Wuersching, "CommonRoad: Vehicle Models", TU Munich 2020, Tab. 6'

PACKAGE = "commonroad-vehicle-models"


def vehicle_id(vehicle: int | str) -> int:
    """The CommonRoad vehicle id (1, 2, 3) of an id, a short name or a preset name.

    Examples
    --------
    >>> from fwsens.commonroad import vehicle_id
    >>> vehicle_id("bmw-320i"), vehicle_id("vw-vanagon-commonroad"), vehicle_id(1)
    (2, 3, 1)
    """
    if isinstance(vehicle, int) and not isinstance(vehicle, bool) and vehicle in VEHICLES:
        return vehicle
    if isinstance(vehicle, str):
        for k, (short, _) in VEHICLES.items():
            if vehicle.strip().lower() in (short, f"{short}-commonroad", str(k)):
                return k
    accepted = ", ".join(f"{k} or {short!r}" for k, (short, _) in VEHICLES.items())
    raise ValueError(f"CommonRoad vehicle {vehicle!r} is unknown; accepted {accepted} "
                     "(or a CommonRoad parameter object)")


def load_parameters(vehicle: int | str) -> Any:
    """CommonRoad's parameter object of a vehicle: ``vehiclemodels.parameters_vehicleN()``.

    Raises ImportError naming the extra when ``commonroad-vehicle-models`` is not installed.
    """
    k = vehicle_id(vehicle)
    require_extra("commonroad", ("vehiclemodels",), f"CommonRoad vehicle {k}", [f"{PACKAGE}>=3.0"])
    module = importlib.import_module(f"vehiclemodels.parameters_vehicle{k}")
    return getattr(module, f"parameters_vehicle{k}")()


def _number(obj: Any, path: str) -> float:
    value = obj
    for part in path.split("."):
        if not hasattr(value, part):
            raise ValueError(f"CommonRoad parameters: {type(obj).__name__} object has no {path!r}; accepted an "
                             "object with m, I_z, a, b and either mu, C_Sf, C_Sr or tire.p_dy1, tire.p_ky1")
        value = getattr(value, part)
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"CommonRoad parameters: {path} = {value!r} is not a number") from None
    if not math.isfinite(x):
        raise ValueError(f"CommonRoad parameters: {path} = {x!r} is not finite")
    return x


def _tyre(p: Any) -> tuple[float, float, float]:
    """(mu, C_Sf, C_Sr): given explicitly, or from the tyre data as ``vehicle_dynamics_st`` derives them."""
    if all(hasattr(p, name) for name in ("mu", "C_Sf", "C_Sr")):
        return _number(p, "mu"), _number(p, "C_Sf"), _number(p, "C_Sr")
    p_dy1, p_ky1 = _number(p, "tire.p_dy1"), _number(p, "tire.p_ky1")
    if p_dy1 == 0.0:
        raise ValueError("CommonRoad parameters: tire.p_dy1 = 0.0 gives no friction coefficient; accepted nonzero")
    c = -p_ky1 / p_dy1
    return p_dy1, c, c


def from_commonroad(vehicle: int | str | Any) -> dict[str, float]:
    """fwsens design variables (m, I, Kf, Kr, lf, lr) of a CommonRoad vehicle, in SI units.

    Parameters
    ----------
    vehicle
        A CommonRoad vehicle id (1 Ford Escort, 2 BMW 320i, 3 VW Vanagon), its short
        or preset name (``"bmw-320i"``, ``"bmw-320i-commonroad"``; these need
        ``commonroad-vehicle-models``), or a parameter object: what
        ``vehiclemodels.parameters_vehicleN()`` returns, or any object with
        attributes ``m``, ``I_z``, ``a``, ``b`` and either ``mu``, ``C_Sf``,
        ``C_Sr`` [1/rad] or ``tire.p_dy1``, ``tire.p_ky1`` (then
        ``mu = p_dy1`` and ``C_Sf = C_Sr = -p_ky1 / p_dy1``, as CommonRoad's
        ``vehicle_dynamics_st`` derives them).

    Returns
    -------
    dict
        ``m`` = m, ``I`` = I_z, ``lf`` = a, ``lr`` = b and per tyre
        ``Kf = mu C_Sf m g lr / (2 L)``, ``Kr = mu C_Sr m g lf / (2 L)`` with
        ``L = lf + lr`` and ``g`` = :data:`G` = 9.81 m/s^2 (the module docstring
        explains the mapping). With these, ``bicycle_fws`` is CommonRoad's
        single-track model at constant speed.

    Raises
    ------
    ImportError
        For an id or name when ``commonroad-vehicle-models`` is not installed
        (a missing package is a MissingDependencyError naming the command that installs it).
    ValueError
        One line, for an unknown id or name, or an object without the attributes
        above or with a value that is not finite or gives a nonpositive variable.

    Examples
    --------
    Any object with CommonRoad's attribute names works, without the package:

    >>> from types import SimpleNamespace
    >>> from fwsens.commonroad import from_commonroad
    >>> p = SimpleNamespace(m=1200.0, I_z=1800.0, a=1.1, b=1.5, mu=1.0, C_Sf=20.0, C_Sr=22.0)
    >>> b = from_commonroad(p)
    >>> round(b["Kf"], 3), round(b["Kr"], 3), b["lf"], b["I"]     # 20 * 1200 * 9.81 * 1.5 / (2 * 2.6)
    (67915.385, 54785.077, 1.1, 1800.0)

    With the package: ``from_commonroad(2)`` is the BMW 320i, the preset
    ``bmw-320i-commonroad`` (``fwsens presets``).
    """
    p = load_parameters(vehicle) if isinstance(vehicle, (int, str)) else vehicle
    m, I_z, lf, lr = (_number(p, name) for name in ("m", "I_z", "a", "b"))
    mu, C_Sf, C_Sr = _tyre(p)
    L = lf + lr
    values = {
        "m": m,
        "I": I_z,
        "Kf": mu * C_Sf * m * G * lr / (2.0 * L),
        "Kr": mu * C_Sr * m * G * lf / (2.0 * L),
        "lf": lf,
        "lr": lr,
    }
    for name, x in values.items():
        if not x > 0.0:
            raise ValueError(f"CommonRoad parameters give {name} = {x!r}; accepted positive m, I_z, a, b and "
                             "mu C_Sf, mu C_Sr")
    return values


def package_version() -> str:
    """The installed version of ``commonroad-vehicle-models`` (ImportError naming the extra if missing)."""
    require_extra("commonroad", ("vehiclemodels",), "CommonRoad's vehicle parameters", [f"{PACKAGE}>=3.0"])
    return metadata.version(PACKAGE)


def preset_toml(vehicle: int | str) -> str:
    """The table of ``fwsens/data/presets.toml`` for a CommonRoad vehicle, from the installed package.

    The shipped presets ``ford-escort-commonroad``, ``bmw-320i-commonroad`` and
    ``vw-vanagon-commonroad`` were written by this function (TOML by tomli-w,
    floats in their shortest form that reads back exactly); needs the package.
    """
    k = vehicle_id(vehicle)
    short, car = VEHICLES[k]
    values = from_commonroad(k)
    version = package_version()
    description = (f"{car} (CommonRoad vehicle {k}) as CommonRoad's single-track model: I is the sprung "
                   "mass's yaw inertia; neutral steer by construction (one tyre set for all CommonRoad cars, "
                   "so Kf lf = Kr lr)")
    source = (f"{PACKAGE} {version}, vehiclemodels.parameters_vehicle{k}() (US DOT vehicle dynamics data as "
              f"the package's parameter files say; {PUBLICATION}), "
              "mapped by fwsens.commonroad.from_commonroad: m = m, I = I_z, lf = a, lr = b, "
              "Kf = mu C_Sf m g lr / (2 L), Kr = mu C_Sr m g lf / (2 L), L = a + b, g = 9.81 m/s^2, "
              "mu = tire.p_dy1, C_Sf = C_Sr = -tire.p_ky1 / tire.p_dy1 (as vehicle_dynamics_st)")
    return tomli_w.dumps({f"{short}-commonroad": {"description": description, "source": source, **values}})
