"""Survivability campaigns: a grid of motor faults flown in simulated time by the companion and by PX4 alone.

:mod:`~companion.campaign.grid` reads and expands a grid file, :mod:`~companion.campaign.flight` flies one case,
:mod:`~companion.campaign.runner` runs a campaign on a local process pool or on Ray and streams the results to
parquet, :mod:`~companion.campaign.report` renders the map, the smallest-savable table and the summary.
"""
