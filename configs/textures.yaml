# Prompt-templated texture augmentation (textures/, pipelines/augment_textures.py).
# Override any field on the command line as a dotlist, e.g. `texture.resolution=256 llm.openai.model=llama3`.
# Images are in pixels; seeds are integers; no physical units appear here (texture variants do not change geometry).

variants: 3          # texture variants per original asset (the paper uses 3-5 seeds per object)
seed: 0              # run seed; variant i of asset KEY draws its seed from sha256(seed, KEY, i)
workers: 1           # processes for UV unwrapping + texture synthesis; 1 runs everything in this process
limit: null          # at most this many original assets (in sorted key order); null = all
splits: null         # null = every split; or a list such as [train]
save_every: 8        # library.json is re-read, updated and saved after this many finished assets (and at the end)

prompts:
  # Level 1: filled with the asset's category tag (underscores become spaces) and sent to the language model.
  template: appearance            # which entry of `level1` to use
  system: >-
    You write short, concrete appearance descriptions of everyday objects for a texture generator.
    Answer with the description only, no preamble, no lists.
  level1:
    appearance: >-
      Describe one plausible appearance of a {tag} in one or two sentences: its main material, its colours,
      any surface pattern (stripes, dots, checks, wood grain, marble, speckles), its finish, signs of wear,
      and any printed labels or logos.
    worn: >-
      Describe in one or two sentences how a well-used, second-hand {tag} looks: material, colours, pattern,
      scratches, fading or stains, and any printed labels.
    minimal: "Describe the colours and material of a {tag} in one sentence."
  # Level 2: wraps the description into the texture synthesiser's text prompt.
  level2: >-
    {description} Seamless tileable surface texture of the material, flat even lighting, no shadows,
    no background, high detail.

llm:
  backend: template               # template | openai | transformers
  cache_dir: null                 # null = LIB/textures_cache
  concurrency: 4                  # parallel requests (openai only; local backends run one at a time)
  validation:                     # a failing answer is replaced by the template backend's, with the reason recorded
    min_chars: 12
    max_chars: 400
    refusal_patterns:             # case-insensitive regular expressions
      - "i'?m sorry"
      - "i am sorry"
      - "as an ai"
      - "as a language model"
      - "i can(no|')?t"
      - "i can not"
      - "i(?:'m| am) (?:unable|not able)"
      - "i apologi[sz]e"
      - "i won'?t"
  template:
    model: null                   # null = the built-in vocabulary version (part of every cache key)
  openai:                         # any OpenAI-compatible /v1/chat/completions server (ChatGPT, vLLM, llama.cpp, Ollama)
    base_url: https://api.openai.com/v1
    model: gpt-4o-mini
    api_key_env: OPENAI_API_KEY   # name of the environment variable holding the key; unset is fine for local servers
    temperature: 0.9
    max_tokens: 120
    timeout_s: 30.0               # per request
    retries: 3                    # extra attempts after the first, on connection errors, timeouts, 429 and 5xx
    backoff_s: 1.0                # wait backoff_s * 2**attempt between attempts
  transformers:                   # a local causal LM saved with save_pretrained (tokenizer + model in one folder)
    model_dir: null
    max_new_tokens: 80
    temperature: 0.9
    top_p: 0.95
    device: cpu                   # cpu | cuda | cuda:0 ...
    dtype: float32                # float32 | float16 | bfloat16

texture:
  backend: procedural             # procedural | diffusers
  resolution: 512                 # square texture image, pixels
  procedural: {}
  diffusers:                      # a StableDiffusionPipeline folder (save_pretrained layout with model_index.json)
    model_dir: null
    steps: 25
    guidance_scale: 7.5
    size: 512                     # generation size in pixels (multiple of 8); resized to texture.resolution
    negative_prompt: "shadows, perspective, object, background, text artifacts, blurry"
    seamless: true                # circular padding on every conv of the UNet and VAE: the image tiles
    device: auto                  # auto = cuda when available, else cpu
    dtype: float32                # float32 | float16 (cuda only)

uv:
  min_uv_area: 1.0e-6             # total UV-space triangle area below this counts as "no UVs" and triggers xatlas
