"""What RECAP and its peers share: the episode-collecting algorithm base, episodes, the human, the fleet, the actors."""
