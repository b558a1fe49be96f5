"""The turntable analysis (paper 004): one plant, its views merged by their turntable angle or pose.

``analyze`` runs a log; ``views`` processes, registers and merges the views; ``plant`` splits the stem, finds the
leaves and computes the traits; ``settings`` holds the settings.
"""
