"""The environment pages (docs/environments) as a reader meets them: Gymnasium's sections in order,
the rewards table equal to the weight presets, and each page's Python example runs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from merge_env.envs.rewards import REWARD_PRESETS, REWARD_TERMS

PAGES = Path(__file__).resolve().parents[1] / "docs" / "environments"
ENV_PAGES = ("gym", "parallel", "vector", "whatif", "sb3", "plan-choice")
SECTIONS = ("Description", "Action space", "Observation space", "Rewards", "Starting state",
            "Episode end", "Success", "Info", "Arguments", "Version history")


@pytest.mark.parametrize("page", ENV_PAGES)
def test_page_has_the_summary_box_and_gymnasium_sections_in_order(page: str) -> None:
    text = (PAGES / f"{page}.md").read_text()
    assert re.search(r"^\| (Action Space|Agents) \|", text, re.M), "summary box"
    assert re.search(r"^\| import \|", text, re.M)
    headings = re.findall(r"^## (.+)$", text, re.M)
    assert [h for h in headings if h in SECTIONS] == list(SECTIONS), headings


def test_rewards_table_is_the_presets() -> None:
    text = (PAGES / "gym.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \| [^|]+ \| ([^|]+\|[^|]+) \|$", text, re.M))
    assert set(rows) == set(REWARD_TERMS)
    for term in REWARD_TERMS:
        v1, v0 = (float(c.strip().replace("+", "")) for c in rows[term].split("|"))
        assert (v1, v0) == (getattr(REWARD_PRESETS["v1"], term), getattr(REWARD_PRESETS["v0"], term)), term


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("page", ENV_PAGES)
def test_page_example_runs(page: str) -> None:
    code = re.search(r"```(?:python|{code-cell} python3)\n(.*?)```", (PAGES / f"{page}.md").read_text(), re.S).group(1)
    torch.set_num_threads(1)  # the SB3 example's PPO: one thread, as the other tests
    scope: dict = {"__name__": "env_page"}
    exec(compile(code, f"docs/environments/{page}.md", "exec"), scope)
    assert "obs" in scope or "observations" in scope or "model" in scope
