"""Tiny random diffusers pipelines saved with ``save_pretrained``: the folders ``--prior sd:DIR`` / ``if:DIR`` read.

Built offline (diffusers' ``get_dummy_components`` in miniature): random weights, a byte-level CLIP BPE
vocabulary with a handful of merges, a T5 Unigram vocabulary of a few words. The layouts are the ones
diffusers writes for stable-diffusion-2-1-base and DeepFloyd IF-I, so the loader is exercised exactly as
on downloaded weights; only the sizes differ (SD: 64 px renders -> 8×8 latents; IF: 32 px instead of 64).
"""

from __future__ import annotations

from pathlib import Path

import torch

WORDS = ("a", "chair", "red", "cube", "photo", "of", "front", "side", "back", "overhead", "view", "blurry", "low", "quality")


def _clip_tokenizer(max_length: int):
    from transformers import CLIPTokenizer

    # Byte-level symbols (GPT-2's printable stand-ins for the 256 bytes), their word-final forms,
    # and one merge chain per word in WORDS.
    printable = [*range(ord("!"), ord("~") + 1), *range(ord("¡"), ord("¬") + 1), *range(ord("®"), ord("ÿ") + 1)]
    chars = [chr(b) for b in printable] + [chr(256 + i) for i in range(256 - len(printable))]
    vocab: dict[str, int] = {}
    for tok in chars + [c + "</w>" for c in chars]:
        vocab.setdefault(tok, len(vocab))
    merges: list[tuple[str, str]] = []
    for word in WORDS:
        cur = word[0]
        for i, ch in enumerate(word[1:], start=1):
            right = ch + ("</w>" if i == len(word) - 1 else "")
            merges.append((cur, right))
            cur = cur + right
            vocab.setdefault(cur, len(vocab))
    for special in ("<|startoftext|>", "<|endoftext|>"):
        vocab[special] = len(vocab)
    merges = list(dict.fromkeys(merges))
    return CLIPTokenizer(vocab=vocab, merges=merges, model_max_length=max_length), len(vocab)


def _t5_tokenizer(max_length: int):
    from transformers import T5Tokenizer

    pieces = [("<pad>", 0.0), ("</s>", 0.0), ("<unk>", 0.0), ("▁", -2.0)]
    pieces += [("▁" + w, -1.0) for w in WORDS] + [(",", -1.5)]
    pieces += [(c, -5.0) for c in "abcdefghijklmnopqrstuvwxyz"]
    return T5Tokenizer(vocab=pieces, extra_ids=0, model_max_length=max_length), len(pieces)


def build_tiny_sd(folder: Path, seed: int = 0) -> Path:
    """A tiny Stable Diffusion folder: VAE ×8 (4 blocks), UNet on 8×8 latents, 2-layer CLIP text model."""
    from diffusers import AutoencoderKL, DDIMScheduler, StableDiffusionPipeline, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel

    torch.manual_seed(seed)
    tokenizer, vocab_size = _clip_tokenizer(max_length=16)
    text_encoder = CLIPTextModel(CLIPTextConfig(
        vocab_size=vocab_size, hidden_size=16, intermediate_size=32, num_hidden_layers=2, num_attention_heads=2,
        max_position_embeddings=16, bos_token_id=vocab_size - 2, eos_token_id=vocab_size - 1, pad_token_id=vocab_size - 1,
    ))
    unet = UNet2DConditionModel(
        sample_size=8, in_channels=4, out_channels=4, layers_per_block=1, block_out_channels=(8, 16),
        down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"), up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
        cross_attention_dim=16, attention_head_dim=4, norm_num_groups=4,
    )
    vae = AutoencoderKL(
        in_channels=3, out_channels=3, latent_channels=4, block_out_channels=(4, 4, 4, 4), layers_per_block=1,
        down_block_types=("DownEncoderBlock2D",) * 4, up_block_types=("UpDecoderBlock2D",) * 4, norm_num_groups=2,
        sample_size=64,
    )
    # The scheduler SD 2.1-base ships (scaled_linear betas); SDS only reads alphas_cumprod from it.
    scheduler = DDIMScheduler(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear", clip_sample=False,
                              set_alpha_to_one=False, steps_offset=1, num_train_timesteps=1000)
    pipe = StableDiffusionPipeline(vae=vae, text_encoder=text_encoder, tokenizer=tokenizer, unet=unet, scheduler=scheduler,
                                   safety_checker=None, feature_extractor=None, requires_safety_checker=False)
    pipe.save_pretrained(folder, safe_serialization=True)
    return Path(folder)


def build_tiny_if(folder: Path, seed: int = 0) -> Path:
    """A tiny DeepFloyd IF stage-I folder: pixel UNet (3 -> 6 channels: ε and variance), 2-layer T5 encoder."""
    from diffusers import DDPMScheduler, IFPipeline, UNet2DConditionModel
    from transformers import T5Config, T5EncoderModel

    torch.manual_seed(seed)
    tokenizer, vocab_size = _t5_tokenizer(max_length=16)
    text_encoder = T5EncoderModel(T5Config(vocab_size=vocab_size, d_model=16, d_kv=4, d_ff=32, num_layers=2, num_heads=2,
                                           relative_attention_num_buckets=8))
    # IF-I's UNet config in miniature (text_proj of T5 states, text addition embedding, simple cross attention;
    # cross_attention_dim 32 because the cross-attention group norm has 32 groups).
    unet = UNet2DConditionModel(
        sample_size=32, in_channels=3, out_channels=6, layers_per_block=1, block_out_channels=(8, 16),
        down_block_types=("ResnetDownsampleBlock2D", "SimpleCrossAttnDownBlock2D"), mid_block_type="UNetMidBlock2DSimpleCrossAttn",
        up_block_types=("SimpleCrossAttnUpBlock2D", "ResnetUpsampleBlock2D"), cross_attention_dim=32, encoder_hid_dim=16,
        attention_head_dim=4, addition_embed_type="text", addition_embed_type_num_heads=2, cross_attention_norm="group_norm",
        resnet_time_scale_shift="scale_shift", act_fn="gelu", norm_num_groups=4,
    )
    scheduler = DDPMScheduler(num_train_timesteps=1000, beta_schedule="squaredcos_cap_v2", thresholding=True,
                              dynamic_thresholding_ratio=0.95, sample_max_value=1.0, prediction_type="epsilon",
                              variance_type="learned_range")
    pipe = IFPipeline(tokenizer=tokenizer, text_encoder=text_encoder, unet=unet, scheduler=scheduler, safety_checker=None,
                      feature_extractor=None, watermarker=None, requires_safety_checker=False)
    pipe.save_pretrained(folder, safe_serialization=True)
    return Path(folder)


if __name__ == "__main__":
    import sys

    kind, out = sys.argv[1], Path(sys.argv[2])
    (build_tiny_sd if kind == "sd" else build_tiny_if)(out)
    print(out)
