"""Robustness campaigns: seeded Monte Carlo of pushes, floors and model errors, walked by
every controller variant of a spec (``harpy campaign``)."""

from harpy.campaign.campaign import CampaignResult, run_campaign
from harpy.campaign.sample import CampaignRow, Outcome, SampleSetup
from harpy.campaign.spec import CampaignSpec, load_spec, parse_spec

__all__ = ["CampaignResult", "CampaignRow", "CampaignSpec", "Outcome", "SampleSetup",
           "load_spec", "parse_spec", "run_campaign"]
