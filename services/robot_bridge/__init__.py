"""The robot bridge (arrives with its issue): the real three-arm cell behind the environment
contract (``shared.envs.contract.Environment``), driven by the same source loop as the sim
actors (``shared.acting.source.run_source(cfg, cell, role="bridge")``). The learner tells a
bridge from a sim actor only by its source id and role; tests/integration/test_services.py
runs a scripted cloth through that loop as a bridge into a learner over Zenoh.
"""
