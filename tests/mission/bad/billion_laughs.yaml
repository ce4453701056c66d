# expect: YAML aliases expand this document to more than 10000 nodes
# The "billion laughs": nine levels of nine aliases, 9**9 strings once expanded.
mission: laughs
flies: false
lol0: &l0 "lol"
lol1: &l1 [*l0, *l0, *l0, *l0, *l0, *l0, *l0, *l0, *l0]
lol2: &l2 [*l1, *l1, *l1, *l1, *l1, *l1, *l1, *l1, *l1]
lol3: &l3 [*l2, *l2, *l2, *l2, *l2, *l2, *l2, *l2, *l2]
lol4: &l4 [*l3, *l3, *l3, *l3, *l3, *l3, *l3, *l3, *l3]
lol5: &l5 [*l4, *l4, *l4, *l4, *l4, *l4, *l4, *l4, *l4]  # <-- error: *l4 of lol5 crosses the 10000-node limit
lol6: &l6 [*l5, *l5, *l5, *l5, *l5, *l5, *l5, *l5, *l5]
lol7: &l7 [*l6, *l6, *l6, *l6, *l6, *l6, *l6, *l6, *l6]
lol8: &l8 [*l7, *l7, *l7, *l7, *l7, *l7, *l7, *l7, *l7]
lol9: &l9 [*l8, *l8, *l8, *l8, *l8, *l8, *l8, *l8, *l8]
steps:
  - do: dwell
    duration_s: 1
