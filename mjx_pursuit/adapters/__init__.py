"""Adapters to other frameworks' env APIs (optional extras): `adapters.jaxmarl` for
JaxMARL's `MultiAgentEnv`, `adapters.pettingzoo` for PettingZoo's `ParallelEnv`."""
