"""Which OpenAI-compatible endpoint a run talks to, as data.

An :class:`EndpointSpec` names one model behind one base URL, with its rate limits and
prices. Specs come from command-line flags, from ``$COLUMNA_LLM_*``, or from an endpoints file
(TOML, one table per name)::

    [deepseek]
    base_url = "https://api.deepseek.com/v1"
    model = "deepseek-ai/deepseek-v4-flash"
    api_key_env = "DEEPSEEK_API_KEY"     # the *name* of the variable that holds the key
    max_concurrency = 8                  # requests in flight, for the whole sweep
    requests_per_min = 120               # optional
    price_prompt_per_1m = 0.27           # USD per 1M prompt tokens, optional
    price_completion_per_1m = 1.10

A key is never a field of a spec: the spec holds the name of the environment variable, read
where the request is made. Specs are validated before any cell runs.
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from urllib.parse import urlparse

from columna_gym.validation import is_count, is_finite_real

from .errors import (
    EndpointConfigError,
    MissingAPIKeyError,
    UnknownEndpointError,
    UnknownReasoningProtocolError,
)
from .families import Sampling, family_for

__all__ = [
    "DEFAULT_REMOTE_CONCURRENCY",
    "ENV_FAMILY",
    "EndpointSpec",
    "load_endpoints",
    "resolve_endpoints",
]

ENV_FAMILY = "COLUMNA_LLM_FAMILY"
#: requests in flight to a remote endpoint when nothing else is said
DEFAULT_REMOTE_CONCURRENCY = 4


@dataclass(frozen=True, kw_only=True)
class EndpointSpec:
    """One model behind one OpenAI-compatible base URL.

    Attributes:
        name: label in cell ids and report tables (``C2@name``).
        base_url: ``http(s)://host[:port]/v1``.
        model: the model id sent in each request.
        family: request family (default: inferred from the model id).
        api_key_env: the environment variable holding the key (``None``: no key).
        max_concurrency: requests in flight to this endpoint across the whole sweep.
        requests_per_min: optional rate, shared by the whole sweep.
        price_prompt_per_1m, price_completion_per_1m: USD per 1M tokens, for the report.
        temperature, top_p, reasoning_budget: a pinned sampling setting (e.g. written by
            ``columna-bench doe-select``) that overrides the family's pin; both or neither.
        replicas: further base URLs serving the same model (the embedded server's slots);
            a request holding slot i goes to ``urls[i % len(urls)]``.
        embedded: started by this package (the embedded default).
    """

    name: str
    base_url: str
    model: str
    family: str | None = None
    api_key_env: str | None = None
    max_concurrency: int = DEFAULT_REMOTE_CONCURRENCY
    requests_per_min: float | None = None
    price_prompt_per_1m: float | None = None
    price_completion_per_1m: float | None = None
    temperature: float | None = None
    top_p: float | None = None
    reasoning_budget: int | None = None
    replicas: tuple[str, ...] = ()
    embedded: bool = False

    @property
    def urls(self) -> tuple[str, ...]:
        return (self.base_url, *self.replicas)

    def validate(self, environ: Mapping[str, str] | None = None) -> EndpointSpec:
        """Check everything that can be checked without a request; returns ``self``."""
        env = os.environ if environ is None else environ
        where = f"endpoint {self.name!r}"
        if not ENDPOINT_NAME.fullmatch(str(self.name)):
            raise EndpointConfigError(
                f"{where}: a name of letters, digits, '.', '_' and '-' (it names the cells' "
                "files and transcripts)"
            )
        for url in self.urls:
            u = urlparse(url)
            if u.scheme not in ("http", "https") or not u.netloc:
                raise EndpointConfigError(
                    f"{where}: base URL {url!r} needs a scheme and a host, "
                    "e.g. http://127.0.0.1:8000/v1"
                )
        if not self.model:
            raise EndpointConfigError(f"{where}: no model id")
        try:
            fam = family_for(self.model, self.family)
        except UnknownReasoningProtocolError as exc:
            raise UnknownReasoningProtocolError(
                f"{where}: {exc}; on the command line: --llm-family generic"
            ) from None
        self._check_sampling(where)
        try:
            smp = self.sampling()
        except ValueError as exc:
            raise EndpointConfigError(f"{where}: {exc}") from None
        if smp is not None and smp.reasoning_budget is not None:
            fam.reasoning_body(smp.reasoning_budget)  # no reasoning switch: a named error
        self._check_limits(where)
        if self.api_key_env and not env.get(self.api_key_env):
            raise MissingAPIKeyError(
                f"{where}: the key variable ${self.api_key_env} is named but unset"
            )
        return self

    def _check_sampling(self, where: str) -> None:
        """A pinned setting is whole: temperature and top_p, numbers, both or neither (one
        alone would be sent beside the family's pin of the other); a reasoning budget, a
        whole number of tokens, only with them (alone it would be dropped)."""
        t, p, budget = self.temperature, self.top_p, self.reasoning_budget
        if (t is None) != (p is None):
            raise EndpointConfigError(
                f"{where}: temperature and top_p are pinned together; got temperature={t!r}, "
                f"top_p={p!r}"
            )
        for key in ("temperature", "top_p"):
            if (v := getattr(self, key)) is not None and not is_finite_real(v):
                raise EndpointConfigError(f"{where}: {key} must be a number, got {v!r}")
        if budget is not None and (t is None or not is_count(budget)):
            raise EndpointConfigError(
                f"{where}: reasoning_budget must be a whole number of tokens, given with "
                f"temperature and top_p; got reasoning_budget={budget!r}, temperature={t!r}"
            )

    def _check_limits(self, where: str) -> None:
        """Concurrency a whole number ≥ 1; rate and prices finite numbers (the rate > 0,
        prices ≥ 0): a string or NaN would fail only at the first request or the report."""
        if not is_count(self.max_concurrency) or self.max_concurrency < 1:
            raise EndpointConfigError(
                f"{where}: max_concurrency must be a whole number ≥ 1, got {self.max_concurrency!r}"
            )
        rpm = self.requests_per_min
        if rpm is not None and not (is_finite_real(rpm) and rpm > 0):
            raise EndpointConfigError(
                f"{where}: requests_per_min must be a finite number > 0, got {rpm!r}"
            )
        for key in ("price_prompt_per_1m", "price_completion_per_1m"):
            v = getattr(self, key)
            if v is not None and not (is_finite_real(v) and v >= 0):
                raise EndpointConfigError(
                    f"{where}: {key} must be a finite number ≥ 0 (USD per 1M tokens), got {v!r}"
                )

    def sampling(self) -> Sampling | None:
        """The pinned :class:`~supervisors.llm.families.Sampling`, or ``None``."""
        if self.temperature is None and self.top_p is None:
            return None
        return Sampling(
            temperature=float(self.temperature if self.temperature is not None else 1.0),
            top_p=float(self.top_p if self.top_p is not None else 0.95),
            reasoning_budget=self.reasoning_budget,
        )

    def api_key(self) -> str:
        """The key, read from the environment where the request is made ("" for none)."""
        return os.environ.get(self.api_key_env, "") if self.api_key_env else ""

    def cost_usd(self, prompt_tokens: int, completion_tokens: int) -> float | None:
        """What the tokens cost at the spec's prices; ``None`` when no price is given."""
        if self.price_prompt_per_1m is None and self.price_completion_per_1m is None:
            return None
        return (
            prompt_tokens * (self.price_prompt_per_1m or 0.0)
            + completion_tokens * (self.price_completion_per_1m or 0.0)
        ) / 1e6

    def manifest(self) -> dict:
        """What a run records about the endpoint: everything but a key (it has none)."""
        d = asdict(self)
        d["replicas"] = list(self.replicas)
        return d

    @classmethod
    def from_manifest(cls, d: Mapping) -> EndpointSpec:
        kw = dict(d)
        kw["replicas"] = tuple(kw.get("replicas") or ())
        return cls(**kw)


#: an endpoint's name: it ends cell ids (``C2@name``), so file names
ENDPOINT_NAME = re.compile(r"[A-Za-z0-9._-]+")
#: the fields a table of an endpoints file cannot set (its name is the table's)
_NOT_IN_FILES = ("name", "replicas", "embedded")


def load_endpoints(path: str | Path) -> dict[str, EndpointSpec]:
    """Every table of an endpoints file, by name (validated later, when one is chosen)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise EndpointConfigError(f"endpoints file {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise EndpointConfigError(f"endpoints file {path} is not valid TOML: {exc}") from None
    file_keys = [f.name for f in fields(EndpointSpec) if f.name not in _NOT_IN_FILES]
    out = {}
    for name, table in data.items():
        if not isinstance(table, dict):
            raise EndpointConfigError(f"{path}: {name!r} must be a table ([{name}])")
        if unknown := sorted(set(table) - set(file_keys)):
            raise EndpointConfigError(
                f"{path}: [{name}] has unknown keys {unknown}; valid: {', '.join(file_keys)}"
            )
        for required in ("base_url", "model"):
            if required not in table:
                raise EndpointConfigError(f"{path}: [{name}] needs {required}")
        out[name] = EndpointSpec(name=name, **table)
    return out


def resolve_endpoints(
    *,
    base_url: str | None = None,
    model: str | None = None,
    family: str | None = None,
    api_key_env: str | None = None,
    endpoints_file: str | Path | None = None,
    names: list[str] | None = None,
    max_concurrency: int | None = None,
    requests_per_min: float | None = None,
    environ: Mapping[str, str] | None = None,
) -> list[EndpointSpec] | None:
    """The endpoints a sweep uses, validated, in this precedence: named entries of an
    endpoints file; flags (``base_url``/``model``/``family``/``api_key_env``); then
    ``$COLUMNA_LLM_BASE_URL`` / ``_MODEL`` / ``_FAMILY`` / ``_API_KEY``; ``None`` means the
    embedded default. ``max_concurrency`` / ``requests_per_min`` override every spec."""
    from .client import ENV_API_KEY, ENV_BASE_URL, ENV_MODEL

    env = os.environ if environ is None else environ
    over = {}
    if max_concurrency is not None:
        over["max_concurrency"] = int(max_concurrency)
    if requests_per_min is not None:
        over["requests_per_min"] = float(requests_per_min)
    if names:
        if endpoints_file is None:
            raise EndpointConfigError("--llm NAME needs --llm-endpoints FILE.toml")
        table = load_endpoints(endpoints_file)
        specs = []
        for n in names:
            if n not in table:
                raise UnknownEndpointError(
                    f"unknown endpoint {n!r} in {endpoints_file}; valid: {', '.join(table)}"
                )
            specs.append(replace(table[n], **over).validate(env))
        return specs
    if endpoints_file is not None:
        raise EndpointConfigError("--llm-endpoints needs --llm NAME[,NAME...] to choose from it")
    url = base_url or env.get(ENV_BASE_URL)
    mdl = model or env.get(ENV_MODEL)
    if not url and not mdl:
        if base_url or model or family or api_key_env:
            raise EndpointConfigError("--llm-family / --llm-api-key-env need --llm-base-url")
        return None  # the embedded default
    if not url or not mdl:
        missing = "--llm-base-url / $" + ENV_BASE_URL if not url else "--llm-model / $" + ENV_MODEL
        raise EndpointConfigError(
            f"an LLM endpoint needs a base URL and a model; missing {missing}"
        )
    key_var = api_key_env or (ENV_API_KEY if env.get(ENV_API_KEY) else None)
    spec = EndpointSpec(
        name=_name_for(mdl),
        base_url=url,
        model=mdl,
        family=family or env.get(ENV_FAMILY) or None,
        api_key_env=key_var,
    )
    return [replace(spec, **over).validate(env)]


def _name_for(model: str) -> str:
    """A cell-id-safe label for a model id (``org/model-1.5`` → ``model-1.5``)."""
    tail = model.rsplit("/", 1)[-1]
    return "".join(ch if ch.isalnum() or ch in "-." else "-" for ch in tail) or "endpoint"
