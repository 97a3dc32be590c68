"""Planning: one attempt's throw (`CandidatePlanner`) and the retry-until-hit loop (`RetryLoop`).

Pure computation, no I/O: the HIL layer gives it a sampler and an executor.
"""
