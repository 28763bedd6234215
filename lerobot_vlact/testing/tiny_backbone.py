"""Write a tiny, random-weight Qwen3-VL backbone plus a working processor, fully offline.

The result loads like a real Qwen3-VL checkpoint (``from_pretrained`` on the model, tokenizer,
image processor, processor and config) and is meant for fast CPU tests.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from tokenizers import Regex, Tokenizer, models, normalizers, pre_tokenizers, trainers
from transformers import (
    Qwen2Tokenizer,
    Qwen2VLImageProcessor,
    Qwen3VLConfig,
    Qwen3VLForConditionalGeneration,
    Qwen3VLProcessor,
    Qwen3VLVideoProcessor,
)

from lerobot_vlact.output_folder import new_output_folder

# Qwen3-VL's special tokens, in the order Qwen assigns their ids (right after the BPE vocab).
SPECIAL_TOKENS = [
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|object_ref_start|>",
    "<|object_ref_end|>",
    "<|box_start|>",
    "<|box_end|>",
    "<|quad_start|>",
    "<|quad_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|vision_pad|>",
    "<|image_pad|>",
    "<|video_pad|>",
]

# Same pre-tokenisation as Qwen2/Qwen3 tokenizers.
PRETOKENIZE_REGEX = (
    r"""(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+|\s+(?!\S)|\s+"""
)

BPE_VOCAB_SIZE = 1200
SPARE_IDS = 64  # room for new special tokens without resizing the embeddings

CORPUS = """\
The robot is a Franka Panda arm with a parallel gripper and two cameras: one on the wrist and one in front.
Task: pick up the black bowl and place it on the plate. Pick up the bowl between the plate and the cookie box.
Open the top drawer of the cabinet and put the bowl inside. Close the bottom drawer, then open the middle drawer.
Put the cream cheese in the bowl. Put the ketchup in the basket. Put the wine bottle on top of the cabinet.
Turn on the stove and put the moka pot on it. Turn off the stove. Push the plate to the front of the stove.
Put both the alphabet soup and the tomato sauce in the basket. Pick up the orange juice and place it in the basket.
Put the white mug on the left plate and put the yellow and white mug on the right plate.
Pick up the book and place it in the back compartment of the caddy. Stack the red block on the green block.
Move the spoon next to the fork, wipe the table with the sponge, fold the towel, and pour water into the cup.
Grasp the handle, lift the lid, rotate the knob clockwise, slide the tray, press the button, release the object.
Place the salad dressing, the butter, the milk, the chocolate pudding and the bbq sauce on the shelf.
The gripper moves left, right, up, down, forward and backward. The arm reaches toward the target and stops.
What action should the robot take to complete the task? The robot should move its end effector to the goal.
Observation: image of the kitchen scene, joint positions, gripper state. Action: delta position and rotation.
The camera shows a wooden table, a white plate, a black bowl, a red mug, a small box and a metal pan.
Is the drawer open or closed? Where is the bowl? How many objects are on the table? Which one is closest?
Describe the image. There is a counter with a sink, a microwave, a fridge, a toaster and a coffee machine.
First, locate the object. Second, approach it slowly. Third, close the fingers. Finally, lift it and carry it.
If the grasp fails, try again from a different angle. Avoid collisions with the cabinet and the other items.
The episode succeeded after forty steps. The policy predicts a chunk of actions from the current observation.
Language models read text as tokens; vision encoders read pixels as patches; both share one hidden space.
Numbers and units: 0 1 2 3 4 5 6 7 8 9 10 20 50 100 0.5 1.25 -3 45 degrees, 12 cm, 3 seconds, 30 Hz.
Hello! Thank you. Yes, no, maybe. Please, sorry, good, bad, fast, slow, near, far, big, small, tall, short.
She said: "put it down," and he did. It's the robot's turn; they're ready, we've started, I'll wait.
Colors: red, green, blue, yellow, orange, purple, pink, brown, gray, black, white. Shapes: cube, sphere, cylinder.
Days and time: today, tomorrow, yesterday, morning, evening, night, minute, hour, week, month, year, always, never.
People work in offices, schools, hospitals, factories and farms; children play in the garden near the river.
Computers process information quickly, but learning from demonstrations still requires careful data collection.
Weather report: sunny, cloudy, rainy, windy, snowy, warm, cold, humid, dry; temperature rising during afternoon.
Animals such as cats, dogs, horses, birds, fish, rabbits, sheep, cows and elephants live in different places.
Mathematics includes addition, subtraction, multiplication, division, geometry, algebra, probability, statistics.
Household objects: chair, sofa, lamp, window, door, carpet, pillow, blanket, mirror, clock, bucket, scissors, bottle.
Food and drink: bread, rice, pasta, cheese, apple, banana, carrot, potato, onion, soup, tea, coffee, juice, sugar.
Verbs of manipulation: grab, hold, drop, throw, catch, insert, remove, attach, detach, twist, squeeze, flip, shake.
Spatial words: above, below, behind, beside, inside, outside, under, over, between, around, across, along, through.
Researchers evaluate generalization across unseen scenes, novel objects, changed layouts and different instructions.
Training uses gradient descent, mini batches, learning rate schedules, weight decay, checkpoints and validation.
An important question remains: does the pretrained representation transfer to new embodiments and environments?
Everyone agreed that the experiment was interesting, although several results were surprising and unexplained.
The user asks the assistant a question and the system answers; the assistant replies to the user.
The quick brown fox jumps over the lazy dog while the kitchen robot keeps working on its long-horizon task.
"""


def _train_bpe() -> tuple[dict[str, int], list[tuple[str, str]]]:
    """Train a small byte-level BPE on the built-in corpus; return its vocab and merges."""
    bpe = Tokenizer(models.BPE())
    bpe.normalizer = normalizers.NFC()
    bpe.pre_tokenizer = pre_tokenizers.Sequence(
        [
            pre_tokenizers.Split(Regex(PRETOKENIZE_REGEX), behavior="isolated"),
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
        ]
    )
    trainer = trainers.BpeTrainer(
        vocab_size=BPE_VOCAB_SIZE,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    bpe.train_from_iterator(CORPUS.splitlines(), trainer=trainer)
    trained = json.loads(bpe.to_str())["model"]
    return trained["vocab"], [tuple(pair) for pair in trained["merges"]]


CHAT_TEMPLATE = (
    "{%- for message in messages -%}"
    "{{- '<|im_start|>' + message['role'] + '\\n' -}}"
    "{%- if message['content'] is string -%}{{- message['content'] -}}"
    "{%- else -%}{%- for part in message['content'] -%}"
    "{%- if part['type'] == 'image' or 'image' in part -%}"
    "{{- '<|vision_start|><|image_pad|><|vision_end|>' -}}"
    "{%- elif part['type'] == 'video' or 'video' in part -%}"
    "{{- '<|vision_start|><|video_pad|><|vision_end|>' -}}"
    "{%- elif part['type'] == 'text' -%}{{- part['text'] -}}"
    "{%- endif -%}{%- endfor -%}{%- endif -%}"
    "{{- '<|im_end|>\\n' -}}"
    "{%- endfor -%}"
    "{%- if add_generation_prompt -%}{{- '<|im_start|>assistant\\n' -}}{%- endif -%}"
)


def make_tokenizer() -> Qwen2Tokenizer:
    """A Qwen2-style byte-level BPE tokenizer with Qwen3-VL's special tokens."""
    vocab, merges = _train_bpe()
    # eos starts as <|endoftext|> so that the special tokens get Qwen's id order; then it becomes <|im_end|>.
    tokenizer = Qwen2Tokenizer(
        vocab=vocab,
        merges=merges,
        unk_token=None,
        eos_token="<|endoftext|>",
        pad_token="<|endoftext|>",
        model_max_length=32768,
    )
    tokenizer.add_special_tokens({"additional_special_tokens": SPECIAL_TOKENS})
    tokenizer.eos_token = "<|im_end|>"
    tokenizer.chat_template = CHAT_TEMPLATE
    return tokenizer


# Named sizes: "tiny" for tests and the demo, "mid" for CPU benchmarks (a few % of the 4B model).
SIZES = {
    "tiny": dict(hidden=64, intermediate=128, layers=2, heads=4, kv_heads=2, vision_hidden=64, vision_depth=2),
    "mid": dict(hidden=512, intermediate=1536, layers=8, heads=8, kv_heads=4, vision_hidden=256, vision_depth=4),
    # Qwen3-VL-4B's published dimensions (head_dim 128 there; the vision tower keeps 16 heads).
    "4b": dict(hidden=2560, intermediate=9728, layers=36, heads=32, kv_heads=8, vision_hidden=1024,
               vision_depth=24, head_dim=128, vision_intermediate=4096, vision_heads=16,
               deepstack=[5, 11, 17], vocab=151936),
}


def make_config(tokenizer: Qwen2Tokenizer, size: str = "tiny") -> Qwen3VLConfig:
    """A small Qwen3-VL config (see `SIZES`) whose special-token ids match ``tokenizer``."""
    dims = SIZES[size]
    ids = {tok: tokenizer.convert_tokens_to_ids(tok) for tok in SPECIAL_TOKENS}
    vocab_size = dims.get("vocab", -(-(len(tokenizer) + SPARE_IDS) // 64) * 64)
    text = dict(
        vocab_size=vocab_size,
        hidden_size=dims["hidden"],
        intermediate_size=dims["intermediate"],
        num_hidden_layers=dims["layers"],
        num_attention_heads=dims["heads"],
        num_key_value_heads=dims["kv_heads"],
        head_dim=dims.get("head_dim", 16),
        max_position_embeddings=4096,
        # Interleaved M-RoPE: the (t, h, w) sections sum to head_dim / 2.
        rope_parameters={
            "rope_type": "default",
            "rope_theta": 5_000_000.0,
            "mrope_section": [24, 20, 20] if dims.get("head_dim") == 128 else [4, 2, 2],
            "mrope_interleaved": True,
        },
        bos_token_id=ids["<|endoftext|>"],
        eos_token_id=ids["<|im_end|>"],
        pad_token_id=ids["<|endoftext|>"],
        tie_word_embeddings=True,
    )
    vision = dict(
        depth=dims["vision_depth"],
        hidden_size=dims["vision_hidden"],
        intermediate_size=dims.get("vision_intermediate", 2 * dims["vision_hidden"]),
        num_heads=dims.get("vision_heads", 4),
        patch_size=16,
        temporal_patch_size=2,
        spatial_merge_size=2,
        out_hidden_size=dims["hidden"],
        num_position_embeddings=2304 if size == "4b" else 256,  # learned square grid, interpolated
        deepstack_visual_indexes=dims.get("deepstack", [0]),
    )
    return Qwen3VLConfig(
        text_config=text,
        vision_config=vision,
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
        tie_word_embeddings=True,  # as Qwen3-VL-2B/4B
    )


def make_processor(tokenizer: Qwen2Tokenizer) -> Qwen3VLProcessor:
    """A Qwen3VLProcessor with image/video processors set up as in Qwen3-VL-4B-Instruct."""
    common = dict(patch_size=16, temporal_patch_size=2, merge_size=2, image_mean=[0.5] * 3, image_std=[0.5] * 3)
    image_processor = Qwen2VLImageProcessor(size={"shortest_edge": 65536, "longest_edge": 16777216}, **common)
    video_processor = Qwen3VLVideoProcessor(size={"shortest_edge": 4096, "longest_edge": 25165824}, **common)
    return Qwen3VLProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        video_processor=video_processor,
        chat_template=CHAT_TEMPLATE,
    )


def make_tiny_backbone(out_dir: str | Path, seed: int = 0, size: str = "tiny", overwrite: bool = False) -> Path:
    """Write a random-weight small Qwen3-VL model and its processor to ``out_dir``; return the path.

    A folder that holds anything is refused unless ``overwrite``, which replaces it whole."""
    out_dir = Path(out_dir)
    with new_output_folder(out_dir, overwrite) as staging:
        tokenizer = make_tokenizer()
        torch.manual_seed(seed)
        model = Qwen3VLForConditionalGeneration._from_config(make_config(tokenizer, size), dtype=torch.float32)
        model.save_pretrained(staging, safe_serialization=True)
        make_processor(tokenizer).save_pretrained(staging)
    return out_dir


def main() -> None:
    """Console entry point: ``vlact-make-tiny-backbone OUT_DIR [--seed N] [--size tiny|mid] [--overwrite]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", choices=sorted(SIZES), default="tiny")
    parser.add_argument("--overwrite", action="store_true", help="replace OUT_DIR if it holds anything")
    args = parser.parse_args()
    try:
        print(make_tiny_backbone(args.out_dir, seed=args.seed, size=args.size, overwrite=args.overwrite))
    except FileExistsError as error:
        parser.exit(2, f"{parser.prog}: error: {error}\n")


if __name__ == "__main__":
    main()
