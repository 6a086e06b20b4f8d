"""Deployment: ONNX export of saved policies (``hmpzoo.deploy.onnx``)."""
