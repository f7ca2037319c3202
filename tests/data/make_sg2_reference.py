"""Record reference outputs of the OFFICIAL stylegan2-ada-pytorch generator on the CPU.

Run from the official checkout:  cd /tmp/sg2 && python /work/main/tests/data/make_sg2_reference.py OUTDIR
Writes OUTDIR/sg2_tiny_weights.safetensors (state dict only, architecture in metadata) and
OUTDIR/sg2_tiny_reference.npz (inputs and outputs). Also writes /tmp/sg2_ref/official_tiny.pkl
(the real official pickle, for a local loader check; never shipped).
"""
import sys, json, copy, pickle
import numpy as np
import torch
sys.path.insert(0, '.')
import dnnlib
from training import networks
from safetensors.torch import save_file

out = sys.argv[1]
torch.manual_seed(20240601)
init_kwargs = dict(z_dim=64, c_dim=0, w_dim=64, img_resolution=64, img_channels=3,
                   mapping_kwargs=dict(num_layers=2),
                   synthesis_kwargs=dict(channel_base=1024, channel_max=64, num_fp16_res=0, conv_clamp=None))
G = networks.Generator(**copy.deepcopy(init_kwargs))
# Give every parameter/buffer a non-trivial value (biases and noise strengths start at 0).
with torch.no_grad():
    for name, p in G.named_parameters():
        if name.endswith('noise_strength'):
            p.copy_(torch.rand([]) * 0.5 + 0.1)
        elif name.endswith('bias'):
            p.add_(torch.randn_like(p) * 0.2)
    G.mapping.w_avg.copy_(torch.randn([64]) * 0.3)
G.eval().requires_grad_(False)

N = 3
z = torch.randn([N, 64])
ref = {'z': z.numpy()}
ws1 = G.mapping(z, None)
ws07 = G.mapping(z, None, truncation_psi=0.7)
ws05c = G.mapping(z, None, truncation_psi=0.5, truncation_cutoff=4)
ref['ws_psi1'] = ws1.numpy(); ref['ws_psi07'] = ws07.numpy(); ref['ws_psi05_cut4'] = ws05c.numpy()

# Styles: capture every affine output during one synthesis pass.
captured = {}
hooks = []
for name, mod in G.synthesis.named_modules():
    if name.endswith('.affine'):
        hooks.append(mod.register_forward_hook(lambda m, i, o, name=name[:-len('.affine')]: captured.__setitem__(name, o.detach().clone())))
img_const = G.synthesis(ws07, noise_mode='const')
for h in hooks: h.remove()
ref['style_names'] = np.array(list(captured.keys()))
for k, v in captured.items():
    ref['styles/' + k] = v.numpy()
ref['img_const_psi07'] = img_const.numpy()
ref['img_none_psi07'] = G.synthesis(ws07, noise_mode='none').numpy()
ref['img_G_psi05_cut4_const'] = G(z, None, truncation_psi=0.5, truncation_cutoff=4, noise_mode='const').numpy()
torch.manual_seed(7)
ref['img_random_seed7_psi1'] = G.synthesis(ws1, noise_mode='random').numpy()

# Unfused (training-mode) modulated convolution path.
G.synthesis.train()
ref['img_unfused_const_psi07'] = G.synthesis(ws07, noise_mode='const').numpy()
G.synthesis.eval()

# conv_clamp behaviour: same weights, small clamp.
kw = copy.deepcopy(init_kwargs); kw['synthesis_kwargs']['conv_clamp'] = 0.6
Gc = networks.Generator(**kw).eval().requires_grad_(False)
Gc.load_state_dict(G.state_dict())
ref['img_clamp06_const_psi07'] = Gc.synthesis(ws07, noise_mode='const').numpy()

# Given noise: official code takes it through the noise_const buffers of a copy.
g = torch.Generator().manual_seed(99)
Gn = copy.deepcopy(G)
for name, buf in Gn.named_buffers():
    if name.endswith('noise_const'):
        n = torch.randn(buf.shape, generator=g)
        buf.copy_(n)
        ref['noise/' + name[len('synthesis.'):-len('.noise_const')]] = n.numpy()
ref['img_given_noise_psi07'] = Gn.synthesis(ws07, noise_mode='const').numpy()

sd = {k: v.contiguous() for k, v in G.state_dict().items()}
meta = {'datagen.format': 'datagen.stylegan2/1', 'architecture': json.dumps(init_kwargs, sort_keys=True),
        'licence': 'test fixture: random weights, no licence restrictions',
        'source': 'official stylegan2-ada-pytorch training/networks.py Generator, random init, seed 20240601'}
save_file(sd, f'{out}/sg2_tiny_weights.safetensors', metadata=meta)
np.savez_compressed(f'{out}/sg2_tiny_reference.npz', **ref)

# Real official pickle (embeds official source) for a local, unshipped loader check.
data = dict(G=copy.deepcopy(G), D=None, G_ema=copy.deepcopy(G), augment_pipe=None,
            training_set_kwargs=dnnlib.EasyDict(class_name='training.dataset.ImageFolderDataset', path='x.zip', resolution=64))
with open('/tmp/sg2_ref/official_tiny.pkl', 'wb') as f:
    pickle.dump(data, f)
print('ok', {k: v.shape for k, v in ref.items() if hasattr(v, 'shape')})
