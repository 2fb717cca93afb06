"""Campaigns: many runs, in this process, on a local pool or a Ray cluster; resumable.

- :mod:`.spec`: campaign specs as data (TOML; shipped ones in ``harness/campaigns/``);
- :mod:`.identity`: a run's identity (a hash of its resolved configuration) and what "the
  same log" means;
- :mod:`.runner`: :func:`run_campaign`: plans a campaign, drives a backend, keeps the rows;
- :mod:`.backends`: this process, a local process pool, Ray tasks;
- :mod:`.worker`: one run wherever it flies (``fly``);
- :mod:`.results`: one Parquet row per run;
- :mod:`.report`: the summary and the plots (``viper campaign report DIR``);
- :mod:`.command`: ``viper campaign ...``.
"""

from harness.campaign.runner import CampaignResult, run_campaign
from harness.campaign.spec import Spec, load

__all__ = ["CampaignResult", "Spec", "load", "run_campaign"]
