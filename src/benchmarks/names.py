"""Configuration names, parsed once into a :class:`ConfigName`.

    BASE[+FILTER[:LEVER]][~SAMPLING][@ENDPOINT]

* ``BASE``: a registered configuration (``C0``, ``C3_v2``, ``A_follower``, ``RL`` …, see
  ``benchmarks.CONFIGS`` and :func:`~benchmarks.register_config`) or ``import:module:Class``;
* ``+FILTER``: behind a filter, with the shadow label on: ``gate`` (the counterfactual gate),
  ``lsf`` (the linear predictive safety filter), ``clamp`` (the purity bounds); the gate takes
  a ``:LEVER`` of :data:`GATE_LEVERS`, or several joined by ``+`` (``+gate:hold_applied+feedback``:
  their settings together, spelled in the order of :data:`GATE_LEVERS`) (on a configuration
  that is gated already, C3 say, a lever re-sets its gate; a bare filter there is refused: it
  would be a second filter);
* ``~SAMPLING``: an LLM configuration under a sampling setting, spelled as
  :attr:`Sampling.label <supervisors.llm.families.Sampling.label>`: ``T=0.3_p=0.95_R=off``
  (the ``doe:`` suite's factors are spelled the same way);
* ``@ENDPOINT``: an LLM configuration on one named endpoint of the sweep.

``+gate_recover`` (the name of earlier sweeps) reads as ``+gate:hold_applied``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

from supervisors.llm.endpoints import ENDPOINT_NAME
from supervisors.llm.families import Sampling

__all__ = ["FILTER_NAMES", "GATE_LEVERS", "ConfigName", "UnknownConfigError", "lever_settings"]


class UnknownConfigError(ValueError):
    """A configuration name that does not exist; the message lists the valid ones."""


#: the filters a name can put a configuration behind (``gate.filters.FILTERS``)
FILTER_NAMES = ("gate", "lsf", "clamp")
#: the gate levers of the campaign (issue 4's levers, the relative admission rule, all of
#: them together), each with the shadow label on so that misses are counted
GATE_LEVERS: dict[str, dict] = {
    "paper": {},
    "backoff": {"spec_backoff": "auto"},
    "settle": {"settling_min": 30.0},
    "recover_sub": {"substitute": "recover_toward_spec"},
    "hold_applied": {"first_cycle": "hold_applied"},
    "relative": {"relative": True},
    "all": {
        "spec_backoff": "auto",
        "settling_min": 30.0,
        "substitute": "recover_toward_spec",
        "first_cycle": "hold_applied",
        "relative": True,
    },
    # the gate talks back (docs/gate.md): a blocked proposal goes back to the supervisor with
    # the verdict, up to 3 revisions within the cycle and 240 s
    "feedback": {"feedback": {"rounds": 3, "budget_s": 240.0}},
    # the noise-aware tolerance (docs/gate.md): under analyzers, 1.5 σ of the bias estimate's
    # standard error on the purity constraints (the paper's 1e-6 on the exact column); z
    # chosen on robust16 (seeds 0-9) as the fewest cycle-0 false alarms with no miss beyond
    # 1.5e-3, held out on seeds 10-29 (3 σ admitted misses beyond it)
    "noise": {"noise_tolerance": 1.5},
}


def lever_settings(lever: str | None) -> dict:
    """The gate's settings of a lever, or of levers joined by ``+`` (together; ``None``: the
    paper's gate)."""
    out: dict = {}
    for part in (lever or "paper").split("+"):
        out.update(GATE_LEVERS[part])
    return out


#: filter suffixes of earlier sweeps, read as the (filter, lever) they meant
FILTER_ALIASES = {"gate_recover": ("gate", "hold_applied")}
_GRAMMAR = re.compile(r"([^+~@]+)(?:\+([^~@]*))?(?:~([^@]*))?(?:@(.*))?")
_IMPORT = re.compile(r"import:[\w.]+:\w+")
USAGE = "BASE[+gate[:LEVER]|+lsf|+clamp][~T=<t>_p=<p>_R=off|on<budget>][@ENDPOINT]"


@dataclass(frozen=True, kw_only=True)
class ConfigName:
    """A configuration name as its parts; :meth:`parse` and :meth:`format` round-trip."""

    base: str
    filter: str | None = None
    lever: str | None = None
    sampling: Sampling | None = None
    endpoint: str | None = None

    def __post_init__(self) -> None:
        if re.search(r"[+~@\s]", self.base) or not self.base:
            raise UnknownConfigError(f"{self.base!r} is no base name (no +, ~ or @ in it)")
        if self.base.startswith("import:") and not _IMPORT.fullmatch(self.base):
            raise UnknownConfigError(f"{self.base!r}: use import:module:Class")
        if self.filter is not None and self.filter not in FILTER_NAMES:
            raise UnknownConfigError(
                f"unknown filter suffix +{self.filter}; valid: "
                f"{', '.join('+' + f for f in FILTER_NAMES)}"
            )
        parts = [] if self.lever is None else self.lever.split("+")
        if self.lever is not None and (
            self.filter != "gate"
            or not set(parts) <= set(GATE_LEVERS)
            or len(set(parts)) != len(parts)
            or "+".join(sorted(parts, key=list(GATE_LEVERS).index)) != self.lever
        ):
            raise UnknownConfigError(
                f"unknown lever +{self.filter}:{self.lever}; valid: "
                f"{', '.join('+gate:' + k for k in GATE_LEVERS)}, or several joined by + "
                "(each once, in that order)"
            )
        if self.endpoint is not None and not ENDPOINT_NAME.fullmatch(self.endpoint):
            raise UnknownConfigError(
                f"endpoint name {self.endpoint!r}: letters, digits, '.', '_' and '-' only"
            )

    @classmethod
    def parse(cls, text: str) -> ConfigName:
        """The parts of ``text``; :class:`UnknownConfigError` says what is wrong."""
        m = _GRAMMAR.fullmatch(text) if isinstance(text, str) else None
        if m is None:
            raise UnknownConfigError(f"config name {text!r}: use {USAGE}")
        base, suffix, sampling, endpoint = m.groups()
        filt, lever = None, None
        if suffix is not None:
            filt, _, lever = suffix.partition(":")
            filt, lever = FILTER_ALIASES.get(filt, (filt, lever or None))
            if lever and set(parts := lever.split("+")) <= set(GATE_LEVERS):
                if len(set(parts)) > 1:  # the paper's settings are every lever's start
                    parts = [q for q in parts if q != "paper"]
                lever = "+".join(sorted(parts, key=list(GATE_LEVERS).index))  # one spelling
        if sampling is not None:
            try:
                sampling = Sampling.parse(sampling)
            except ValueError as exc:
                raise UnknownConfigError(f"{text!r}: {exc}") from None
        try:
            return cls(base=base, filter=filt, lever=lever, sampling=sampling, endpoint=endpoint)
        except UnknownConfigError as exc:
            raise UnknownConfigError(f"{text!r}: {exc}") from None

    def format(self) -> str:
        out = self.base
        if self.filter is not None:
            out += f"+{self.filter}" + (f":{self.lever}" if self.lever else "")
        if self.sampling is not None:
            out += f"~{self.sampling.label}"
        return out + (f"@{self.endpoint}" if self.endpoint else "")

    __str__ = format

    def bare(self) -> ConfigName:
        """The same name without its filter (what the filter is compared with)."""
        return replace(self, filter=None, lever=None)

    def on(self, base: str) -> ConfigName:
        """Another base under this name's sampling and endpoint, unfiltered."""
        return replace(ConfigName.parse(base), sampling=self.sampling, endpoint=self.endpoint)
