"""The localizer: core (policies, graph, filter, HoQ), evaluation (metrics, experiments) and the application."""
