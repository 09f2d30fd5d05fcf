"""params.yaml and its profiles against dvc.yaml: every site has a stage, every key a stage reads exists.

``dvc.yaml`` makes each site with the ``twin`` stage (``twin.sites``) or the ``ingest`` stage
(``ingest.sites``) and runs the later stages over ``sites``; ``lightsout stage`` refuses a
params file where these disagree (``lightsout.pipeline.check_sites``).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from lightsout.pipeline import check_sites, notebook_parameters

REPO = Path(__file__).resolve().parents[1]
PROFILES = sorted((REPO / "environment" / "profiles").glob("*.yaml"))


def _lookup(params: dict, dotted: str):
    node = params
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(dotted)
        node = node[part]
    return node


def test_params_is_the_default_profile():
    assert (REPO / "params.yaml").read_text() == (
        REPO / "environment" / "profiles" / "default.yaml"
    ).read_text()


@pytest.mark.parametrize("profile", PROFILES, ids=lambda p: p.stem)
def test_profiles_give_every_site_a_stage_and_every_stage_its_keys(profile):
    params = yaml.safe_load(profile.read_text())
    check_sites(params, profile)
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    for name, stage in stages.items():
        body = stage.get("do", stage)
        for key in body.get("params", []):
            if "${" not in key:  # per-site keys (ingest.sites.${key}) exist once the site does
                _lookup(params, key)
        for s in body["cmd"].split("--section ")[1:]:
            assert isinstance(_lookup(params, s.split()[0]), dict), (name, s)


def test_every_stage_notebook_declares_what_its_sections_pass():
    """The keys of each stage's sections are parameters of its notebook (else papermill fails)."""
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    for stage in stages.values():
        body = stage.get("do", stage)
        words = body["cmd"].split()
        declared = notebook_parameters(REPO / words[2])
        for i, w in enumerate(words):
            if w == "--section":
                assert set(params[words[i + 1]]) <= declared, (words[2], words[i + 1])
            if w == "--key":
                assert words[i + 1] in declared, (words[2], words[i + 1])


def test_check_sites_names_the_site_and_the_key_to_change():
    ok = {"sites": ["pier", "mine"], "twin": {"sites": ["pier"]}, "ingest": {"sites": {"mine": {}}}}
    check_sites(ok)
    with pytest.raises(ValueError, match=r"sites \['lost'\] come from no stage: add each to twin"):
        check_sites({**ok, "sites": ["pier", "lost"]})
    with pytest.raises(ValueError, match=r"\['pier'\] are in both twin.sites and ingest.sites"):
        check_sites({**ok, "ingest": {"sites": {"pier": {}}}})
    check_sites({"twin": {"sites": ["pier"]}})  # a params file without `sites` (a tool's own)
