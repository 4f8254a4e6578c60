// Case 2 domain: 3 mm (x) by 5 mm (y), structured 3 x 5 bilinear quads.
// Physical groups: curves left/right/bottom/top, surface "tissue".
// Mesh with: gmsh -2 strip_3x5.geo -o strip_3x5.msh   (fe2 run meshes it itself from the .geo)
// Change nx, ny for other resolutions (9 x 15: the paper's mesh).
nx = 3; ny = 5;
Lx = 3.0; Ly = 5.0;
Point(1) = {0, 0, 0}; Point(2) = {Lx, 0, 0}; Point(3) = {Lx, Ly, 0}; Point(4) = {0, Ly, 0};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4};
Plane Surface(1) = {1};
Transfinite Curve{1, 3} = nx + 1;
Transfinite Curve{2, 4} = ny + 1;
Transfinite Surface{1};
Recombine Surface{1};
Physical Curve("bottom") = {1};
Physical Curve("right") = {2};
Physical Curve("top") = {3};
Physical Curve("left") = {4};
Physical Surface("tissue") = {1};
