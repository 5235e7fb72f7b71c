"""The vlm process: a scene description of the newest frame (SmolVLM through
llama.cpp or an OpenAI-compatible server), or a stand-in built from the
detections and depth when no VLM weights are there."""
