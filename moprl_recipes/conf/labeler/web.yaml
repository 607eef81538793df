# A person labels through a web page: `python -m moprl_recipes.mop_rl labeler=web` prints
# `label at http://127.0.0.1:8765/?token=...` (docs/teach.md). Needs the [web] extra.
kind: web
wait: true            # true: an episode waits for its queries' answers; false: the loop goes on planning
                      # with the current reward and the answers join at the next reward update
timeout_s: null       # waiting: skip what is still unanswered after this many seconds (null: wait)
host: 127.0.0.1       # the address to bind; another one needs the token (ssh -L is the safer way)
port: 8765            # 0: any free port
token: true           # every request needs the token in the printed URL (false: none, 127.0.0.1 only)
frame_size: 160       # pixels of a frame, for domains that render frames (hopper)
