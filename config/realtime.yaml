# Overlay: run the loop on the wall clock instead of in lockstep (every node).
#   --params-file config/paper.yaml --params-file config/scenarios/NAME.yaml --params-file config/realtime.yaml
/**:
  ros__parameters:
    mode: realtime
