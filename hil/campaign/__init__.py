"""``hil campaign``: fault and tolerance campaigns, from one process to a Dask cluster.

:mod:`~hil.campaign.model` reads campaign files, :mod:`~hil.campaign.plan` expands them
into runs and batches, :mod:`~hil.campaign.execute` runs the batches (in process, local
cluster, external scheduler), :mod:`~hil.campaign.results` writes the Parquet rows and
:mod:`~hil.campaign.report` turns them into Markdown and figures.  See docs/campaign.md.
"""

from hil.campaign.model import Campaign, CampaignError, load_campaign, packaged_campaigns, parse_campaign
from hil.campaign.plan import Plan, build_plan

__all__ = ["Campaign", "CampaignError", "Plan", "build_plan", "load_campaign", "packaged_campaigns", "parse_campaign"]
