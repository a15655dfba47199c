"""Agents for gsom_env: classic AV controllers, SB3 training, the evaluation protocol, the leaderboard."""
