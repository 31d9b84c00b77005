"""The math of HAPI as pure numpy: features, LSTDQ and policy iteration, the API solver, Algorithms 1 and 2,
the model-based choice among trees and the online estimate. Nothing here imports Stable-Baselines3."""
