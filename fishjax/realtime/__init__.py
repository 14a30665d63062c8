"""Live, closed-loop use: a camera stream in, a pose stream out, commands to the robots.

    capture (thread)          tracking loop                 outputs
    camera / URL / file  ->   newest frame -> Tracker  ->   UDP JSON datagram, Python generator,
    keeps the newest frame    (fishjax.track)               tracks.csv + summary, recording
    only, counts the drops

- `capture`: a source read on its own thread that keeps only its newest frame (frames the tracker
  had no time for are counted as dropped, never queued); stalled streams are reopened.
- `loop`: `LiveTracker` / `live(source, ...)`, the tracking loop on the newest frame, and the datagram.
- `publish`: one UDP datagram of JSON per tracked frame; a receiver that is gone costs nothing.
- `calib`: pool metres <-> pixels as a homography (calib.json), from four pool corners or our camera model.
- `pool`: the simulator as a stand-in pool (`fishjax sim serve`): MJPEG over HTTP, commands over UDP.
- `control`: `fishjax formation run`, the live poses -> a formation controller -> command datagrams.
- `cli`: the parsers of `fishjax live`, `fishjax calibrate`, `fishjax sim serve`, `fishjax formation run`.

`fishjax.live` (fishjax/__init__.py) is `loop.live`, imported when first called.
"""
