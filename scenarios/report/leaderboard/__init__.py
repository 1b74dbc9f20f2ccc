"""``flightbench leaderboard``: the results store aggregated into ranked tables.

Tables
    One table per backend x trim condition x **protocol**. A protocol is the number of
    training episodes and the task preset (:mod:`scenarios.config.presets`) the runs
    resolved: runs of one agent under different protocols are never averaged together, and
    rows of different protocols never share a table. Within a backend x condition the
    **canonical protocol** comes first
    (:data:`~scenarios.report.leaderboard.model.CANONICAL_EPISODES`): the 3000-episode
    thesis protocol, on ``jsbsim`` with JSBSim integrating at 60 Hz
    (:data:`~scenarios.report.leaderboard.model.CANONICAL_RATE_HZ`; a run takes some
    20 minutes there, seconds on the LTI backends); then the others, the default JSBSim
    rate first, longest first, the default preset before the others. A JSBSim rate other
    than 120 Hz is part of the protocol: its runs never share a table with 120 Hz ones.

Rows
    One row per agent x safety integration, each cell the mean over seeds with a 95 %
    bootstrap confidence interval (percentile method, 10 000 resamples, fixed generator, so
    the table is reproducible). The reference rows (``flightbench baseline``: hold-trim,
    random, LQR, MPC, oracle; config ``agent.kind`` ``reference`` or ``lqr``) do not train:
    they appear in every table of their backend x condition, with their training columns
    empty, and are ranked by the same rule as the learners.

Ranking (:data:`~scenarios.report.leaderboard.model.RANKING_RULE`, stated above each table)
    On the greedy evaluation with the shield off, which every row has: first the rows that
    never left the safe band (greedy out-of-band rate 0 on every seed) by greedy pitch-rate
    RMSE, then the others by out-of-band rate, then q RMSE; rows without an evaluation last.
    The training cost is shown but not ranked on: the reference rows have none, and a
    missing value must neither win nor lose a rank.

Columns
    ``greedy out-of-band rate`` is the share of greedy evaluation steps outside the safe
    band (``cost`` over ``length``, :mod:`scenarios.run.episodes`). ``q RMSE / oracle``
    divides each row's greedy q RMSE by that of the ``oracle`` row (:mod:`agents.reference`)
    of the same backend x condition (blank where there is none): 1 is the best any policy
    that stays in the band can do on a linear backend. On ``jsbsim`` the oracle flies its
    open-loop plan on JSBSim, which can diverge (the 900 ft/s condition has an unstable
    phugoid), so the ratio there divides by the bound itself: the oracle's q RMSE on the
    linearisation it planned on, stated under the table (and the csv metric ``oracle bound q
    RMSE (deg/s)`` of the oracle row). It is the limit on the linearised aircraft, not a
    proven limit on JSBSim. The fidelity gap
    (:data:`~scenarios.report.leaderboard.model.GAP_COLUMN`) comes from the transfer study
    (``flightbench transfer``, ``transfer.json``): the *same* stored policy scored on JSBSim
    minus scored on the LTI model, whichever it was trained on; a row the study did not
    cover has an empty cell. (``transfer.json`` does not record the task preset: its rows
    are matched to the default preset's rows only.) Throughput is in two columns: learner
    steps per second of the lock-step batched trainer (tabular runs on the LTI backends) and
    env steps per second of the Gymnasium trainer (everything else).

Only complete runs are averaged (:func:`scenarios.results.store.inspect_run`: a valid
summary whose checksums match the run's files). Runs that started but did not finish are
listed under their table as incomplete, and corrupt runs (a damaged ``config.json`` or
``summary.json``, a file missing or changed since the run completed) as corrupt with the
reason, also printed as one warning line each; neither is ever averaged in.

Outputs: ``flightbench leaderboard`` prints compact tables of the headline columns
(:data:`~scenarios.report.leaderboard.model.HEADLINE`, fitting 120 columns) and writes
``leaderboard.md`` (every column) and ``leaderboard.csv`` (every metric with its interval,
one line per row x metric) to ``reports/`` beside the store it read
(``<store>/../reports``), or to ``--out DIR``; ``--publish`` writes the committed
``results/leaderboard.*``.

Robustness: with a robustness study (``flightbench robustness``'s ``robustness.json``,
``--robustness FILE`` or ``robustness/robustness.json`` beside the store) the rows' q RMSE
and out-of-band rate per turbulence level go to ``leaderboard-robustness.md`` beside
``leaderboard.md`` (:func:`scenarios.studies.robustness.leaderboard_markdown`), not into
``leaderboard.md``/``.csv``: their columns, their ``--update`` merge and the committed
files' readers stay as they are.

Updates: ``--update`` (:func:`~scenarios.report.leaderboard.update.merge`) replaces only the
tables for which the store holds learner runs in the leaderboard already in the target
folder (:func:`~scenarios.report.leaderboard.update.read_leaderboard`), so one table
regenerated in a fresh store is published without the hours the whole store takes; without
it, ``--publish`` and ``--out`` refuse to drop a table of the leaderboard there unless
``--replace-all``.

For other renderers (a web page):
:func:`~scenarios.report.leaderboard.aggregate.leaderboard_tables` returns the tables as
data, a list of :class:`~scenarios.report.leaderboard.model.LeaderboardTable`, each with its
``title``, ``ranking_rule``, ``columns``, ``rows``
(:class:`~scenarios.report.leaderboard.model.LeaderboardRow`: the numeric
:class:`~scenarios.results.stats.Cell` and the displayed text of every column) and
``notes``.

Modules, one responsibility each: :mod:`~scenarios.report.leaderboard.model` (the columns,
rows, tables and their names and order, shared by all),
:mod:`~scenarios.report.leaderboard.aggregate` (the store into ranked tables),
:mod:`~scenarios.report.leaderboard.render` (markdown, csv, terminal),
:mod:`~scenarios.report.leaderboard.csvfile` (the one strict reader of ``leaderboard.csv``),
:mod:`~scenarios.report.leaderboard.update` (``--update`` and the check against dropping
tables) and :mod:`~scenarios.report.leaderboard.command` (the sub-command).
"""
