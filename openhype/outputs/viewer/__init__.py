"""The interactive viewer of a trained run (`openhype view RUN`), served by viser.

Convention: the browser draws a splat field's Gaussians itself (the server needs no GPU); a NeRF field
is rendered on the server for the browser's camera and sent as the background image. Modules: `cameras`
(poses between viser and `Camera`), `splats` (Gaussians -> what viser draws, relevancy colours), `scoring`
(the prompt-dependent state: relevancy of the Gaussians and of the current view), `worker` (newest-job
background threads), `app` (the server and its GUI) and `browser` (headless chromium for tests and
screenshots). viser and playwright are imported inside the functions that need them.
"""
