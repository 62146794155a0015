"""Vector-bone retargeting of OpenXR hand skeletons to Shadow Hand joint states, and the 41-d APR features."""
