"""A classic BPF interpreter for socket filters, as the kernel runs them (linux/filter.h).

Enough of the instruction set for the udp_loopback filter and a little more: loads
(absolute, indirect, length, immediate, scratch memory), stores, the ALU, the jumps and
the returns. A load beyond the packet ends the program with 0 (drop), as in the kernel.
The tests check this interpreter against the kernel on real sockets, so its answers
stand for the kernel's.
"""

from __future__ import annotations

from gateway.transport.udp_loopback import Insn

U32 = 0xFFFFFFFF
SCRATCH_SLOTS = 16  # BPF_MEMWORDS

# linux/bpf_common.h
CLASS_MASK, SIZE_MASK, MODE_MASK, OP_MASK, SRC_MASK = 0x07, 0x18, 0xE0, 0xF0, 0x08
LD, LDX, ST, STX, ALU, JMP, RET, MISC = range(8)
W, H, B = 0x00, 0x08, 0x10
IMM, ABS, IND, MEM, LEN, MSH = 0x00, 0x20, 0x40, 0x60, 0x80, 0xA0
K_SRC, X_SRC = 0x00, 0x08
ADD, SUB, MUL, DIV, OR, AND, LSH, RSH, NEG, MOD, XOR = (0x00, 0x10, 0x20, 0x30, 0x40, 0x50,
                                                      0x60, 0x70, 0x80, 0x90, 0xA0)
JA, JEQ, JGT, JGE, JSET = 0x00, 0x10, 0x20, 0x30, 0x40
RET_A = 0x10
TAX, TXA = 0x00, 0x80
_SIZES = {W: 4, H: 2, B: 1}


class BpfError(ValueError):
    """A program the kernel would refuse or that runs off its end."""


def _alu(op: int, a: int, operand: int) -> int:
    if op in (DIV, MOD) and operand == 0:
        msg = "division by zero"
        raise BpfError(msg)
    results = {
        ADD: lambda: a + operand, SUB: lambda: a - operand, MUL: lambda: a * operand,
        DIV: lambda: a // operand, OR: lambda: a | operand, AND: lambda: a & operand,
        LSH: lambda: a << (operand & 31), RSH: lambda: a >> (operand & 31),
        NEG: lambda: -a, MOD: lambda: a % operand, XOR: lambda: a ^ operand,
    }
    return results[op]() & U32


def run(program: list[Insn], packet: bytes) -> int:
    """Run ``program`` on ``packet`` (what the socket filter sees); its return value."""
    a = x = 0
    mem = [0] * SCRATCH_SLOTS
    pc = 0
    while True:
        if not 0 <= pc < len(program):
            msg = f"program ran off its end at {pc}"
            raise BpfError(msg)
        code, jt, jf, k = program[pc]
        pc += 1
        cls = code & CLASS_MASK
        if cls in (LD, LDX):
            mode, size = code & MODE_MASK, code & SIZE_MASK
            if mode in (ABS, IND):
                at = k + (x if mode == IND else 0)
                n = _SIZES[size]
                if at + n > len(packet):
                    return 0  # the kernel ends the program: the packet is dropped
                value = int.from_bytes(packet[at:at + n], "big")
            elif mode == LEN:
                value = len(packet)
            elif mode == MEM:
                value = mem[k]
            elif mode == IMM:
                value = k
            elif mode == MSH and cls == LDX:
                if k >= len(packet):
                    return 0
                value = (packet[k] & 0x0F) * 4
            else:
                msg = f"unknown load {code:#x}"
                raise BpfError(msg)
            if cls == LD:
                a = value
            else:
                x = value
        elif cls == ST:
            mem[k] = a
        elif cls == STX:
            mem[k] = x
        elif cls == ALU:
            a = _alu(code & OP_MASK, a, x if code & SRC_MASK else k)
        elif cls == JMP:
            op = code & OP_MASK
            if op == JA:
                pc += k
                continue
            operand = x if code & SRC_MASK else k
            taken = {JEQ: a == operand, JGT: a > operand, JGE: a >= operand,
                     JSET: bool(a & operand)}[op]
            pc += jt if taken else jf
        elif cls == RET:
            return a if code & RET_A else k
        elif cls == MISC:
            if code & 0xF8 == TXA:
                a = x
            else:
                x = a
        else:
            msg = f"unknown instruction class {code:#x}"
            raise BpfError(msg)
