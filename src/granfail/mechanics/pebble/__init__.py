"""A combinatorial count of the mechanisms of a disk packing (docs/method/pebble.md): the spins and
gear modes of the sticking contacts exactly, the centres and walls by a pebble game, incremental
across status changes; on plain arrays (of the rest of granfail it uses only
:func:`granfail.dem.contacts.find_rattlers`)."""
from .common import WALL_AXIS, PebbleCount, bars_from_status
from .game import PebbleGame, count_mechanisms
from .hypergraph import HypergraphPebbleGame
from .network import PebbleTracker, count_network, network_arrays

__all__ = ["WALL_AXIS", "HypergraphPebbleGame", "PebbleCount", "PebbleGame", "bars_from_status", "count_mechanisms",
           "network_arrays", "count_network", "PebbleTracker"]
