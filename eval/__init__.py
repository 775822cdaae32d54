"""eval: metrics, benchmark runner, planners, closed-loop runner, decision logs, reports, CLI."""
