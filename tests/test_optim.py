"""UniformAdam: one step size per tensor (the largest entry's); uniform=False groups are plain Adam."""

import torch

from meshfusion.optim import UniformAdam


def test_first_step_keeps_the_gradient_shape():
    p = torch.nn.Parameter(torch.zeros(3))
    opt = UniformAdam([p], lr=1.0, eps=0.0)
    p.grad = torch.tensor([2.0, -0.2, 0.0])
    opt.step()
    # Adam would move every non-zero entry by lr; here the largest moves by lr, the others in proportion
    torch.testing.assert_close(p.detach(), torch.tensor([-1.0, 0.1, 0.0]))


def test_non_uniform_group_matches_torch_adam():
    torch.manual_seed(0)
    a = torch.nn.Parameter(torch.randn(5))
    b = torch.nn.Parameter(a.detach().clone())
    ours = UniformAdam([{"params": [a], "uniform": False}], lr=0.05)
    ref = torch.optim.Adam([b], lr=0.05)
    for _ in range(4):
        g = torch.randn(5)
        a.grad, b.grad = g.clone(), g.clone()
        ours.step()
        ref.step()
    torch.testing.assert_close(a.detach(), b.detach())


def test_state_round_trips_through_a_checkpoint(tmp_path):
    from meshfusion.checkpoint import load_checkpoint, optimizer_from_tensors, optimizer_to_tensors, save_checkpoint

    p = torch.nn.Parameter(torch.ones(4))
    opt = UniformAdam([p], lr=0.1)
    p.grad = torch.tensor([1.0, 2.0, 3.0, 4.0])
    opt.step()
    tensors, meta = optimizer_to_tensors(opt)
    save_checkpoint(tmp_path / "o.safetensors", tensors, {"optimizer": meta})
    loaded, m = load_checkpoint(tmp_path / "o.safetensors")
    q = torch.nn.Parameter(p.detach().clone())
    opt2 = UniformAdam([q], lr=0.1)
    optimizer_from_tensors(opt2, loaded, m["optimizer"])
    p.grad = q.grad = torch.tensor([0.5, 0.5, 0.5, 0.5])
    opt.step()
    opt2.step()
    torch.testing.assert_close(p.detach(), q.detach())
