"""The one settings object of synthesis and point completion.

Every command that synthesizes or completes points (synth, infer, eval,
eval-propagation, map, edit) builds one :class:`SynthesisSettings` from its
arguments (``usdexpr.cli._common.settings_from_args``) and passes it down;
each default is declared here once, and each value has one validator, which
the command line uses as its argparse ``type`` too.
"""

import math
from dataclasses import dataclass, fields, replace

from .. import tolerances
from ..core.propagation import INFERENCE
from ..core.synthesis import INTERPOLATIONS, METHODS, TEETH_FROM
from ..errors import InputError

__all__ = ["SynthesisSettings", "DEFAULTS", "SettingsError", "validate", "INFERENCE_CHOICES", "resolve_inference"]

#: The values of ``SynthesisSettings.inference``: 'auto' or one of the methods.
INFERENCE_CHOICES = ("auto",) + tuple(INFERENCE)


def resolve_inference(inference, subject):
    """The inference method ``inference`` means for ``subject``: 'auto' is 'prior' where the
    subject carries a shape prior, else 'hierarchical'; the others stand for themselves."""
    if inference != "auto":
        return inference
    return "prior" if subject.prior is not None else "hierarchical"


class SettingsError(InputError):
    """A synthesis or completion setting has a value outside its valid range."""


def _choice(valid):
    def check(value):
        if value not in valid:
            raise SettingsError(f"{value!r} is not valid; valid: {', '.join(valid)}")
        return value
    return check


def _finite(positive):
    valid = "a finite number > 0" if positive else "a finite number >= 0"

    def check(value):
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise SettingsError(f"invalid number {value!r}; valid: {valid}") from None
        if isinstance(value, bool) or not (math.isfinite(v) and (v > 0 if positive else v >= 0)):
            raise SettingsError(f"must be {valid}, got {value}")
        return v
    return check


def _count(minimum):
    valid = f"an integer >= {minimum}"

    def check(value):
        try:
            v = int(value)
        except (TypeError, ValueError):
            raise SettingsError(f"invalid integer {value!r}; valid: {valid}") from None
        if isinstance(value, bool) or (isinstance(value, float) and v != value) or v < minimum:
            raise SettingsError(f"must be {valid}, got {value}")
        return v
    return check


#: One validator per setting: value -> the value as stored, or a SettingsError saying what would be valid.
VALIDATORS = {
    "method": _choice(METHODS),
    "locality": _finite(positive=False),
    "interpolation": _choice(INTERPOLATIONS),
    "teeth_from": _choice(TEETH_FROM),
    "inference": _choice(INFERENCE_CHOICES),
    "prior_noise": _finite(positive=True),
    "iterations": _count(1),
    "tolerance": _finite(positive=False),
}


def validate(name, value):
    """``value`` checked (and converted) by the validator of setting ``name``; a SettingsError if invalid."""
    return VALIDATORS[name](value)


@dataclass(frozen=True)
class SynthesisSettings:
    """How a frame is synthesized and how its missing points are completed.

    Attributes
    ----------
    method : {'usdexpr', 'global', 'warp_only'}
        Per-subregion synthesis (the paper), one global blend, or the
        neutral warped alone (baselines).
    locality : float
        Weight of the convex weights' locality term (``usdexpr.core.qp``);
        0 is the paper's eq. 2.
    interpolation : {'cubic', 'linear'}
        How the warp to the target geometry samples.
    teeth_from : {'all', 'teeth'}
        The examples the teeth region is composited from.
    inference : {'auto', 'prior', 'hierarchical'}
        How missing points are inferred: the subject's shape prior, the
        paper's hierarchical PCA propagation (sec. 10.1), or ``'auto'`` (the
        default): the prior where the subject has one (its error is lower
        on the sample and on real tracks, docs/measurements.md), else
        hierarchical. :func:`resolve_inference` decides.
    prior_noise : float
        With ``inference='prior'``: the known points' error variance, px^2.
    iterations : int
        Propagation's iteration limit.
    tolerance : float
        Propagation stops when the known points' mean change between two
        iterations is below this (px).
    """

    method: str = "usdexpr"
    locality: float = tolerances.QP_LOCALITY
    interpolation: str = "cubic"
    teeth_from: str = "all"
    inference: str = "auto"
    prior_noise: float = tolerances.PRIOR_NOISE_PX2
    iterations: int = tolerances.PROPAGATION_MAX_ITER
    tolerance: float = tolerances.PROPAGATION_TOL

    def __post_init__(self):
        for f in fields(self):
            try:
                value = validate(f.name, getattr(self, f.name))
            except SettingsError as e:
                raise SettingsError(f"setting {f.name}: {e}") from None
            object.__setattr__(self, f.name, value)

    def replace(self, **changes):
        """A copy with ``changes`` applied (and validated)."""
        return replace(self, **changes)

    def synthesizer(self, subject, prepared=None, threads=None):
        """The :class:`usdexpr.core.synthesis.Synthesizer` of ``subject`` with these settings (``prepared``:
        its per-subject arrays, :meth:`usdexpr.core.synthesis.Synthesizer.prepared`, when known;
        ``threads``: the synthesizer's, None or 1)."""
        from ..core.synthesis import Synthesizer

        return Synthesizer(subject, teeth_from=self.teeth_from, locality=self.locality,
                           interpolation=self.interpolation, prepared=prepared,
                           threads=threads)

    def to_dict(self):
        """The settings as JSON-ready values (recorded beside what they made)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


#: The defaults, for argparse and for callers that change nothing.
DEFAULTS = SynthesisSettings()
