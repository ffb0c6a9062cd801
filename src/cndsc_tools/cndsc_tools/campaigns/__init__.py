"""Campaigns: sweeps and Monte-Carlo over controllers, examples, gains and disturbances
(:func:`cndsc_tools.campaigns.campaign.run_campaign`)."""
