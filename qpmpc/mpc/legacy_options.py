"""The linearization arguments ``TrackingMPC`` took before they moved into ``MPCConfig``.

``TrackingMPC(config, reference, "previous", 3)``, ``TrackingMPC(config, reference,
linearization="previous")`` and ``TrackingMPC(config, reference, settings=LinearizationSettings(
...))`` still work for one release, with a ``DeprecationWarning``: the options given are set on
the config (``settings=`` taking precedence over the others, as before).
"""

from __future__ import annotations

import warnings

from ..core.config import LINEARIZATION_FIELDS, LinearizationSettings, MPCConfig

#: The old positional parameters after ``config, reference``, in their order.
POSITIONAL = (*LINEARIZATION_FIELDS, "prepare_terminal")


def fold_legacy_options(
    config: MPCConfig, args: tuple, kwargs: dict, settings: object
) -> tuple[MPCConfig, bool | None]:
    """``(config with the old linearization arguments set, prepare_terminal if passed
    positionally)``; warns once per call if any old argument was given."""
    if len(args) > len(POSITIONAL):
        raise TypeError(
            f"TrackingMPC takes config and reference (and keywords), got {2 + len(args)} "
            "positional arguments"
        )
    unknown = sorted(set(kwargs) - set(LINEARIZATION_FIELDS))
    if unknown:
        raise TypeError(f"TrackingMPC got unexpected keyword argument(s): {', '.join(unknown)}")
    given = dict(zip(POSITIONAL, args, strict=False))
    for k in kwargs:
        if k in given:
            raise TypeError(f"TrackingMPC got multiple values for argument {k!r}")
    given.update(kwargs)
    prepare = given.pop("prepare_terminal", None)
    if settings is not None:
        if not isinstance(settings, LinearizationSettings):
            raise TypeError(
                f"settings must be a LinearizationSettings, got {type(settings).__name__}"
            )
        given = {k: getattr(settings, k) for k in LINEARIZATION_FIELDS}
    if not given and prepare is None:
        return config, None
    warnings.warn(
        "TrackingMPC's linearization arguments (positional, linearization=..., settings=) are "
        "deprecated and will be removed in the next release: set them on the config, e.g. "
        "MPCConfig(linearization='previous') or config.replace(sqp_iterations=3)",
        DeprecationWarning,
        stacklevel=3,
    )
    return (config.replace(**given) if given else config), prepare
