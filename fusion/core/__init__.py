"""The localization core: observations, policies, factor graph, Kalman filter, HoQ."""
