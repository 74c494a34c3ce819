"""ssao-service: ambient occlusion, normal and depth images of a triangle mesh over HTTP."""

__version__ = "0.1.0"
