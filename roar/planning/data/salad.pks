# The salad scenario's operators in PKS notation (seed, Figure 3.6; pour completes the set).
# Affordance predicates (PPobj, cutWith, ...) are the ROAR-compatible ones: see roar.predicate.

action pick_place(?obj, ?with, ?from, ?to){
    preconds: K(PPobj(?obj)) & K(on(?obj, ?from)) & K(!on(?obj, ?to)) & K(PPwith(?with)) & K(free(?with))
              & K(PPto(?to))
    effects: add(Kf, !on(?obj, ?from)), add(Kf, on(?obj, ?to))
}

action cut(?obj, ?with, ?on){
    preconds: K(cutObj(?obj)) & K(on(?obj, ?on)) & K(!cut(?obj)) & K(cutWith(?with)) & K(cutOn(?on))
    effects: add(Kf, cut(?obj))
}

action pour(?obj, ?with, ?from, ?to){
    preconds: K(pourObj(?obj)) & K(in(?obj, ?from)) & K(!in(?obj, ?to)) & K(pourWith(?with)) & K(free(?with))
              & K(pourInto(?to))
    effects: add(Kf, !in(?obj, ?from)), add(Kf, in(?obj, ?to))
}

action drop(?obj, ?with, ?from, ?in){
    preconds: K(dropObj(?obj)) & K(on(?obj, ?from)) & K(!in(?obj, ?in)) & K(dropWith(?with)) & K(free(?with))
              & K(dropInto(?in))
    effects: add(Kf, !on(?obj, ?from)), add(Kf, in(?obj, ?in))
}

action stir(?obj, ?with){
    preconds: K(stirObj(?obj)) & K(!stirred(?obj)) & K(stirWith(?with))
    effects: add(Kf, stirred(?obj))
}
