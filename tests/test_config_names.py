"""Configuration names: one typed value (parse / format round-trip), one meaning of +gate,
named errors for bad names, and register_config."""

import dataclasses

import pytest
from hypothesis import given
from hypothesis import strategies as st

from benchmarks import CONFIGS, Config, ConfigName, UnknownConfigError, get_config, register_config
from benchmarks.cells import doe_grid
from benchmarks.configs import registered
from benchmarks.names import GATE_LEVERS
from supervisors.llm.families import Sampling

filters = st.one_of(
    st.tuples(st.none(), st.none()),
    st.tuples(st.just("gate"), st.one_of(st.none(), st.sampled_from(sorted(GATE_LEVERS)))),
    st.tuples(st.sampled_from(["lsf", "clamp"]), st.none()),
)
samplings = st.one_of(
    st.none(),
    st.builds(
        Sampling,
        temperature=st.integers(0, 200).map(lambda i: i / 100),
        top_p=st.integers(1, 100).map(lambda i: i / 100),
        reasoning_budget=st.one_of(st.none(), st.integers(1, 10**5)),
    ),
)
names = st.builds(
    lambda base, f, sampling, endpoint: ConfigName(
        base=base, filter=f[0], lever=f[1], sampling=sampling, endpoint=endpoint
    ),
    st.sampled_from([*sorted(CONFIGS), "import:pkg.mod:Cls", "pol:x"]),
    filters,
    samplings,
    st.one_of(st.none(), st.from_regex(r"[A-Za-z0-9_.\-]{1,12}", fullmatch=True)),
)


@given(names)
def test_parse_and_format_round_trip(name):
    text = name.format()
    assert ConfigName.parse(text) == name
    assert ConfigName.parse(text).format() == text == str(name)


@given(st.sampled_from(sorted(CONFIGS)), filters)
def test_every_registered_base_behind_every_filter_resolves_to_its_name(base, f):
    key = ConfigName(base=base, filter=f[0], lever=f[1])
    gated = CONFIGS[base].gate is not None
    if f[0] is not None and gated and not (f[1] and CONFIGS[base].filter == "gate"):
        with pytest.raises(UnknownConfigError, match="already gated"):
            get_config(key)
        return
    cfg = get_config(key.format())
    if f[1] == "paper" and not gated:  # one gate, one name: the paper's gate is +gate
        key = ConfigName(base=base, filter="gate")
    assert cfg.name == key.format() and cfg.key == key
    assert get_config(cfg.name).name == cfg.name  # the canonical name is a fixed point
    if f[0] is not None:
        assert cfg.filter == f[0] and cfg.gate["shadow"] is True and cfg.role == "supervisor"
        assert cfg.gate == {**GATE_LEVERS[f[1] or "paper"], "shadow": True}


def test_plus_gate_means_one_thing_wherever_it_appears():
    """RL+gate and C1_agent_backend+gate were literal keys without the shadow label (and the
    latter without a twin); now every NAME+gate is NAME behind the paper's gate, labelled."""
    for base in ("RL", "C1_agent_backend", "A_follower", "RL_unconstrained", "C2_v2"):
        cfg = get_config(f"{base}+gate")
        assert cfg.gate == {"shadow": True} and cfg.filter == "gate"
        assert cfg.ungated_twin == base and cfg.role == "supervisor"
        bare = get_config(base)
        assert (cfg.backend, cfg.supervisor, cfg.mpc, cfg.batchable) == (
            bare.backend,
            bare.supervisor,
            bare.mpc,
            bare.batchable,
        )
    # a lever re-sets the gate of a gated configuration; its ungated twin stays the twin
    c3 = get_config("C3_v2+gate:hold_applied")
    assert c3.gate == {"first_cycle": "hold_applied", "shadow": True}
    assert c3.ungated_twin == "C2_v2" and c3.llm["prompt"] == "v2_disambiguated"
    # sampling and endpoint carry over to the twin
    assert get_config("C3~T=0.3_p=0.95_R=off@a").ungated_twin == "C2~T=0.3_p=0.95_R=off@a"
    assert get_config("C2+gate@a").ungated_twin == "C2@a"


def test_old_spellings_read_as_the_names_they_meant():
    assert ConfigName.parse("RL+gate_recover") == ConfigName.parse("RL+gate:hold_applied")
    assert get_config("C1_agent_backend+gate_recover").name == "C1_agent_backend+gate:hold_applied"
    old, new = doe_grid("doe:T=0,0.6:p=0.95,1:R=off"), doe_grid("doe:T=0,0.6_p=0.95,1_R=off")
    assert old == new and [s.label for s in new] == [
        "T=0_p=0.95_R=off",
        "T=0_p=1_R=off",
        "T=0.6_p=0.95_R=off",
        "T=0.6_p=1_R=off",
    ]


@pytest.mark.parametrize(
    ("name", "match"),
    [
        ("A_follower+shield", r"valid: \+gate, \+lsf, \+clamp"),
        ("C0+gate:nope", r"valid: \+gate:paper, \+gate:backoff"),
        ("C0+lsf:paper", r"unknown lever \+lsf:paper"),
        ("C2~T=0.3:p=0.95", r"use T=<t>_p=<p>_R=off"),
        ("C9", r"unknown config 'C9'; valid: C0, C1, "),
        ("C0~T=0_p=1_R=off", r"only LLM configurations take ~sampling"),
        ("C0@ep", r"only LLM configurations take @endpoint"),
        ("C3+gate", r"already gated"),
        ("C3_v2+lsf", r"already gated"),
        ("", r"use BASE\[\+gate\[:LEVER\]"),
        ("import:nomodule", r"import:module:Class"),
        ("C2@", r"endpoint name ''"),
    ],
)
def test_bad_names_are_named_with_what_is_valid(name, match):
    with pytest.raises(UnknownConfigError, match=match):
        get_config(name)


def test_register_config_extends_every_name_form(registry):
    mine = Config(
        name="pol:mine",
        backend="mpc",
        supervisor="fixed_spec",
        protocol="agent",
        batchable=True,
    )
    assert registered() == ()
    assert register_config(mine) is mine and registered() == (mine,)
    gated = get_config("pol:mine+gate:hold_applied")
    assert gated.ungated_twin == "pol:mine" and gated.batchable
    assert gated.gate == {"first_cycle": "hold_applied", "shadow": True}
    assert register_config(mine) is mine  # the same one again is no change
    other = Config(name="pol:mine", backend="pid", supervisor="fixed_spec", protocol="agent")
    with pytest.raises(UnknownConfigError, match="exists"):
        register_config(other)
    register_config(other, replace=True)
    assert get_config("pol:mine").backend == "pid"
    for bad in ("pol:mine+gate", "x~T=0_p=1_R=off", "import:a:B"):
        with pytest.raises(UnknownConfigError, match="base name"):
            register_config(Config(name=bad, backend="pid", supervisor="x", protocol="agent"))


def test_the_settings_digest_is_the_same_in_every_process():
    """A store records it and a resume compares it: a setting that is an object (a gate
    substitute) was digested by its repr, its address, so no other process could resume."""
    import os
    import subprocess
    import sys

    code = (
        "from dataclasses import replace; from benchmarks import get_config;"
        "from gate.policies import LastAccepted; c = get_config('A_follower+gate:noise');"
        "print(replace(c, gate={**c.gate, 'substitute': LastAccepted()}).settings_digest)"
    )
    digests = {
        subprocess.run(
            [sys.executable, "-c", code],
            env={**os.environ, "PYTHONHASHSEED": seed},
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        for seed in ("0", "1")
    }
    from gate.policies import LastAccepted

    cfg = get_config("A_follower+gate:noise")
    here = dataclasses.replace(cfg, gate={**cfg.gate, "substitute": LastAccepted()})
    assert digests == {here.settings_digest}
    assert here.settings_digest != cfg.settings_digest

    class Other:  # another substitute with the same (no) attributes: its type tells them apart
        pass

    other = dataclasses.replace(cfg, gate={**cfg.gate, "substitute": Other()})
    assert other.settings_digest != here.settings_digest

    # a field at its default is left out: one added later with a default changes no digest
    @dataclasses.dataclass(frozen=True, kw_only=True)
    class Wider(Config):
        notes: str | None = None

    fields = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    assert Wider(**fields).settings_digest == cfg.settings_digest
    assert Wider(**fields, notes="x").settings_digest != cfg.settings_digest
