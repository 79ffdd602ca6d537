"""Monte Carlo campaigns around the paper's scenarios (Sec. 4.2.4 is the model).

A campaign flies ``runs`` flights (seeds ``0 ... runs-1``) of each controller on one
scenario. Each seed draws, independently of the controller, a perturbed world around the
scenario (:func:`draw_flight`, ``draws``); :func:`fly` flies it and returns one plain
row; the engine (:func:`run_campaign`, ``engine``, with ``flight``, ``cluster``, ``batching``
and ``summary``) sends the flights to a Dask cluster
(a local cluster of processes, or a running one given by its address) and writes every row
into a SQLite store (:class:`CampaignStore`, ``store``) as soon as it arrives, so an
interrupted campaign resumes where it stopped. ``plots`` draws the campaign's figures
and ``progress`` its progress bar; the command line is ``quadmpc campaign``
(:mod:`quadmpc.cli`); ``scheduler`` reaches a running scheduler (plain or TLS) and
says in one line why it cannot. docs/design/campaigns.md "Campaigns" gives the distributions, the store's
schema and the semantics of resume and worker loss.
"""
from .draws import DEFAULT_DRAW, DRAW_SALT, DRAW_VERSION, DrawSettings, FlightDraw, draw_flight
from .engine import CampaignResult, run_campaign
from .flight import fly
from .progress import ProgressBar
from .scheduler import SchedulerError
from .store import WALL_CLOCK_FIELDS, CampaignStore, campaign_config, mse_column, row_columns
from .summary import format_summary, summarize

__all__ = ["DRAW_SALT", "DRAW_VERSION", "DrawSettings", "DEFAULT_DRAW", "FlightDraw", "draw_flight",
           "fly", "row_columns", "mse_column", "WALL_CLOCK_FIELDS", "CampaignStore", "campaign_config",
           "CampaignResult", "ProgressBar", "run_campaign", "summarize", "format_summary", "SchedulerError"]
