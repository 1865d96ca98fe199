# Building one compact tower (Ugur & Piater, "Tower building experiment", Fig. 6) on ROAR's stack effects.
#
# Pair facts, from roar.interaction (object = the one below, other_object = the one released above it):
#   piles(?below, ?above)    piled-up: ?above rests on ?below, one level higher
#   inserts(?below, ?above)  inserted-in: ?above goes into ?below, the height stays
#   covers(?below, ?above)   covered: ?above comes down around ?below, the height stays
# tumbled-over has no operator: it is never planned; a pair ROAR knows nothing about has no fact either.
# The next object is released onto the one added last (top), as in the seed's paper.
# Heights are objects h0, h1, ...: height(?h) is the tower's height now; next(?h, ?n) exists only up to the
# bound H of the goal, so no plan can exceed it; floor(h0) is the empty table.

action place(?obj, ?h, ?n){
    preconds: K(free(?obj)) & K(height(?h)) & K(floor(?h)) & K(next(?h, ?n))
    effects: add(Kf, !free(?obj)), add(Kf, top(?obj)), add(Kf, !height(?h)), add(Kf, height(?n))
}

action pile(?below, ?above, ?h, ?n){
    preconds: K(piles(?below, ?above)) & K(top(?below)) & K(free(?above)) & K(height(?h)) & K(next(?h, ?n))
    effects: add(Kf, !top(?below)), add(Kf, top(?above)), add(Kf, !free(?above)),
             add(Kf, !height(?h)), add(Kf, height(?n))
}

action insert(?below, ?above){
    preconds: K(inserts(?below, ?above)) & K(top(?below)) & K(free(?above))
    effects: add(Kf, !top(?below)), add(Kf, top(?above)), add(Kf, !free(?above))
}

action cover(?below, ?above){
    preconds: K(covers(?below, ?above)) & K(top(?below)) & K(free(?above))
    effects: add(Kf, !top(?below)), add(Kf, top(?above)), add(Kf, !free(?above))
}

# Recovery (the monitor's, never planned: no plan's facts give rests): take the top object off again. ?above is
# free, ?below is the top, and the height goes back to what it was before ?above came (?p; the same level when
# ?above went into or around ?below).
action unstack(?below, ?above, ?h, ?p){
    preconds: K(rests(?below, ?above)) & K(top(?above)) & K(height(?h)) & K(next(?p, ?h))
    effects: add(Kf, !top(?above)), add(Kf, top(?below)), add(Kf, free(?above)), add(Kf, !rests(?below, ?above)),
             add(Kf, !height(?h)), add(Kf, height(?p))
}
