00001 &
\\
00001 %
\\
00005 &
\\
00005 %
\\
00007 &
\\
00007 %
\\
E0010 &
\\
E0010 # Tool.Name("Probe1")
\\
E0010 %
\\
E0020 &
\\
E0020 # FoundTool.Name("RefTool"), FoundTool.Id("123")
\\
E0020 %
\\
E0030 &
\\
E0030 # Tool.GoToPar.Speed(30.32)
\\
E0030 %
\\
E0040 &
\\
E0040 # Tool.PtMeasPar.Accel(809.0), Tool.PtMeasPar.Accel.Max(3000)
\\
E0040 %
\\
E0050 &
\\
E0050 # Tool.GoToPar.Accel.Act(1200.0), Tool.Name("Probe1")
\\
E0050 %
\\
E0060 &
\\
E0060 # Tool.PtMeasPar.Approach(10), Tool.PtMeasPar.Retract(10), Tool.PtMeasPar.Search(20.0)
\\
E0060 %
\\
E0070 &
\\
E0070 # Tool.Alignment(0.0, 0.6, 0.8)
\\
E0070 %
\\
E0080 &
\\
E0080 # Tool.Alignment(0.8, 0.6, 0.0, 0.0, 0.0, 1.0)
\\
E0080 %
\\
E0090 &
\\
E0090 # Tool.CollisionVolume(OBB,150,10,530,50,50,500, 1,0,0, 0,1,0, 0,0,1)
\\
E0090 %
\\
E0100 &
\\
E0100 # Tool.CollisionVolume(OBB,150,10,530, 50,50,500, 1,0,0, 0,1,0, 0,0,1, OBB,300,35,225, 40,40,400, 0,1,0, 1,0,0, 0,0,1), Tool.Name("Probe1")
\\
E0100 %
\\
E0110 &
\\
E0110 # FoundTool.GoToPar.Speed.Def(25.0), Tool.PtMeasPar.Approach.Def(10.0)
\\
E0110 %
\\
E0120 &
\\
E0120 # Tool.CollisionVolume(), Tool.PtMeasPar.Approach.Def(10.0)
\\
E0120 %
\\
09999 &
\\
09999 %
\\
:
:
