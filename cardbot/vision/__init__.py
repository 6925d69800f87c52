"""Card vision: find playing cards in a camera frame (localise) and read rank and suit (identify).

The entry point is `cardbot.vision.detector.detect(image_bgr, image_to_table=None)`.
"""
